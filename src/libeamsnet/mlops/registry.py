"""The MLflow model registry: one registered model per pattern, champion/challenger aliases.

* Name: ``libeamsnet-<pattern>`` (``model_name``), e.g. ``libeamsnet-missing-2-4``, with the
  registered-model tag ``pattern=<pattern>``. A name that exists with another (or no) ``pattern`` tag
  is refused (``RegistryError``), never overwritten.
* ``register_version`` adds a version tagged ``test_vaf``, ``data_source``, ``run_id``, ``pattern``,
  ``split``. One run gives at most one version per (data source, split).
* ``promote`` compares only versions with the same ``data_source`` and ``split`` (VAF on different
  data is not comparable):

  - ``champion-<source>``: the version with the highest test VAF among that source's versions. A tie
    keeps the incumbent; without an incumbent the lower version number wins.
  - ``champion``: the champion of the data source of the pipeline that ran ``promote`` last, i.e.
    ``champion`` == ``champion-<current source>`` after every promote. Loading
    ``models:/libeamsnet-<pattern>@champion`` gives the best model for the current data;
    ``@champion-akit`` pins a source.
  - ``challenger`` / ``challenger-<source>``: the newest version of that source when it did not beat
    the champion (left where it was when the newest version became champion).
  - Versions whose VAF is missing/NaN rank below every number.

  Nothing is deleted (versions, tags or aliases); an alias that already points at the right version
  is not set again, so running promote twice changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable

from ..errors import LibeamsnetError

PREFIX = "libeamsnet-"
CHAMPION = "champion"
CHALLENGER = "challenger"
VERSION_TAGS = ("test_vaf", "data_source", "run_id", "pattern", "split")


class RegistryError(LibeamsnetError):
    """A registry operation that would mix patterns or otherwise corrupt the registry."""


def model_name(pattern: str) -> str:
    return f"{PREFIX}{pattern}"


def source_alias(alias: str, data_source: str) -> str:
    """``champion-akit``: aliases allow letters, digits, '_' and '-'."""
    safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in data_source)
    return f"{alias}-{safe}"


def _client(client=None):
    if client is not None:
        return client
    from mlflow import MlflowClient

    return MlflowClient()


def _not_found(e) -> bool:
    return getattr(e, "error_code", "") == "RESOURCE_DOES_NOT_EXIST" or "not found" in str(e).lower()


def ensure_registered_model(client, name: str, pattern: str):
    """The registered model ``name`` for ``pattern``, created (with its ``pattern`` tag) if absent;
    RegistryError if it exists for another pattern."""
    from mlflow.exceptions import MlflowException

    try:
        rm = client.get_registered_model(name)
    except MlflowException as e:
        if not _not_found(e):
            raise
        try:
            rm = client.create_registered_model(
                name, tags={"pattern": pattern, "libeamsnet": "true"},
                description=f"LiBeamsNet for DVL pattern {pattern}: regresses the missing beams from the "
                            "available beams and 1 s of IMU; aliases champion / challenger (docs/mlflow.md)")
        except MlflowException:
            rm = client.get_registered_model(name)  # created meanwhile by another process
    have = rm.tags.get("pattern")
    if have != pattern:
        raise RegistryError(f"registered model {name!r} exists for pattern {have!r}, not {pattern!r}: refusing to "
                            f"add a {pattern} version to it (nothing was changed; rename that model or register "
                            f"under {model_name(pattern)!r})")
    return rm


def versions(client, name: str) -> list:
    """All versions of ``name`` (oldest first); [] if the model does not exist."""
    from mlflow.exceptions import MlflowException

    try:
        found = list(client.search_model_versions(f"name = '{name}'", max_results=10000))
    except MlflowException as e:
        if _not_found(e):
            return []
        raise
    return sorted(found, key=lambda v: int(v.version))


def find_version(client, name: str, run_id: str, data_source: str | None = None, split: str | None = None):
    """The version of ``name`` registered from ``run_id`` (optionally for that source/split), or None."""
    for v in versions(client, name):
        t = v.tags
        if t.get("run_id") == run_id and (data_source is None or t.get("data_source") == data_source) \
                and (split is None or t.get("split") == split):
            return v
    return None


def _vaf_tag(test_vaf) -> str:
    return "nan" if test_vaf is None or not math.isfinite(float(test_vaf)) else repr(float(test_vaf))


def register_version(run_id: str, model_uri: str, pattern: str, test_vaf: float | None, data_source: str,
                     split: str = "test", *, client=None, name: str | None = None):
    """Register ``model_uri`` (e.g. ModelInfo.model_uri ``models:/m-...``) as a new version of
    ``libeamsnet-<pattern>`` -> the ModelVersion (``.version``). A version already registered from
    ``run_id`` for this source and split is returned instead of adding another."""
    import mlflow

    from .store import store_lock, with_retry

    client = _client(client)
    name = name or model_name(pattern)
    uri = client.tracking_uri
    tags = {"test_vaf": _vaf_tag(test_vaf), "data_source": data_source, "run_id": run_id, "pattern": pattern,
            "split": split}
    with store_lock(uri):
        with_retry(ensure_registered_model, client, name, pattern)
        existing = find_version(client, name, run_id, data_source, split)
        if existing is not None:
            return existing
        previous = mlflow.get_tracking_uri()
        mlflow.set_tracking_uri(uri)
        try:
            mv = with_retry(mlflow.register_model, model_uri, name, tags=tags)
        finally:
            mlflow.set_tracking_uri(previous)
    return client.get_model_version(name, mv.version)


# ------------------------------------------------------------------------------------ promotion
@dataclass
class PromotionRow:
    pattern: str
    registered_model: str
    data_source: str
    champion_version: str | None
    champion_vaf: float | None
    candidate_version: str | None
    candidate_vaf: float | None
    previous_champion: str | None
    action: str  # first champion | promoted | kept | unchanged | no versions

    def as_dict(self) -> dict:
        return asdict(self)


def _vaf(v) -> float:
    try:
        x = float(v.tags.get("test_vaf", "nan"))
    except ValueError:
        return -math.inf
    return x if math.isfinite(x) else -math.inf


def _alias_version(client, name: str, alias: str) -> str | None:
    from mlflow.exceptions import MlflowException

    try:
        return str(client.get_model_version_by_alias(name, alias).version)
    except MlflowException:
        return None


def _set_alias(client, name: str, alias: str, version: str) -> bool:
    """Point ``alias`` at ``version`` unless it already does; True if it changed."""
    from .store import with_retry

    if _alias_version(client, name, alias) == str(version):
        return False
    with_retry(client.set_registered_model_alias, name, alias, str(version))
    return True


def promote_pattern(client, pattern: str, data_source: str, split: str = "test") -> PromotionRow:
    name = model_name(pattern)
    mine = [v for v in versions(client, name)
            if v.tags.get("data_source") == data_source and v.tags.get("split", "test") == split]
    if not mine:
        return PromotionRow(pattern, name, data_source, None, None, None, None, None, "no versions")
    by_version = {str(v.version): v for v in mine}
    champ_alias, chall_alias = source_alias(CHAMPION, data_source), source_alias(CHALLENGER, data_source)
    incumbent = _alias_version(client, name, champ_alias)
    incumbent = incumbent if incumbent in by_version else None
    newest = mine[-1]
    best_vaf = max(_vaf(v) for v in mine)
    tied = [v for v in mine if _vaf(v) == best_vaf]
    champion = by_version[incumbent] if incumbent is not None and _vaf(by_version[incumbent]) == best_vaf else tied[0]
    champ_v, newest_v = str(champion.version), str(newest.version)

    changed = _set_alias(client, name, champ_alias, champ_v)
    changed |= _set_alias(client, name, CHAMPION, champ_v)
    if newest_v != champ_v:
        changed |= _set_alias(client, name, chall_alias, newest_v)
        changed |= _set_alias(client, name, CHALLENGER, newest_v)
    if incumbent is None:
        action = "first champion"
    elif champ_v != incumbent:
        action = "promoted"
    else:
        action = "kept" if changed else "unchanged"
    fmt = lambda x: None if x == -math.inf else x
    return PromotionRow(pattern, name, data_source, champ_v, fmt(_vaf(champion)), newest_v,
                        fmt(_vaf(newest)), incumbent, action)


def promote(patterns: Iterable[str], data_source: str, client=None, split: str = "test") -> list[PromotionRow]:
    """Move the aliases of every pattern's registered model (see the module docstring)."""
    from .store import store_lock

    client = _client(client)
    with store_lock(client.tracking_uri):
        return [promote_pattern(client, p, data_source, split) for p in patterns]


def format_table(rows: list[PromotionRow]) -> str:
    """pattern | champion | its test VAF | candidate (newest) | its VAF | action."""
    f = lambda x: "-" if x is None else f"{x:.3f}"
    head = ("pattern", "champion", "champion VAF %", "candidate", "candidate VAF %", "action")
    body = [(r.pattern, f"v{r.champion_version}" if r.champion_version else "-", f(r.champion_vaf),
             f"v{r.candidate_version}" if r.candidate_version else "-", f(r.candidate_vaf), r.action) for r in rows]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, body)])
