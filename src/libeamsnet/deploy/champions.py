"""The models ``predict`` and ``export`` use: a pattern's registry champion, or a fixed set of models."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import LibeamsnetError
from ..mlops import family_flavor, flavor, registry
from ..mlops.store import TrackingConfig, check_reachable, resolve_uri
from ..models.inference import network_gravity, predict_missing
from ..models.net import LiBeamsNet
from ..patterns import get_pattern
from ..uris import mask, redact, sqlite_path


class PredictError(LibeamsnetError):
    """The recording cannot be processed as asked (no champion for a needed pattern, no prior, ...)."""


@dataclass
class LoadedModel:
    """A champion as loaded from the registry (``serving``: flavor.LiBeamsNetServing for the network,
    family_flavor.FamilyServing for another family)."""

    pattern: str
    serving: object
    name: str
    version: str
    alias: str
    run_id: str | None = None
    alignment: str | None = None  # the training run's window.alignment param, when logged

    @property
    def uri(self) -> str:
        return f"models:/{self.name}/{self.version}"

    @property
    def family(self) -> str:
        return getattr(self.serving, "family", "libeamsnet")

    @property
    def gravity(self) -> float:
        """The g [m/s^2] its acc input is taken without (window.gravity: remove); 0: the raw specific force."""
        return network_gravity(self.serving.model)

    def missing(self, acc: np.ndarray, gyro: np.ndarray, beams_avail: np.ndarray, batch_size: int) -> np.ndarray:
        """(N, n_missing) m/s regressed missing beams, whatever the family (acc and gyro (N, 3, W))."""
        return predict_missing(self.serving.model, acc, gyro, beams_avail, batch_size)


def build_serving(model_dir: Path):
    """The serving object of a downloaded MLflow model folder, network or other family."""
    family_data = model_dir / flavor.DATA_DIR / "model"
    if (family_data / family_flavor.SERVING_FILE).is_file():
        return family_flavor.build_from_dir(family_data)
    return flavor.build_from_dir(model_dir / flavor.DATA_DIR)


class ChampionModels:
    """Champions from the MLflow registry, loaded once each (no pickle: rebuilt from the weights).

    ``tracking_uri``: default ``mlops.store.resolve_uri`` ($MLFLOW_TRACKING_URI, else the
    repository's ``sqlite:///<repo>/mlruns/mlflow.db``). A sqlite store that does not exist is an
    error (it is never created here)."""

    def __init__(self, tracking_uri: str | None = None, alias: str = "champion", start=None):
        self.uri = tracking_uri or resolve_uri(TrackingConfig(), start)
        self.alias = alias
        db = sqlite_path(self.uri)
        if db is not None and not db.is_file():
            raise PredictError(
                f"no MLflow store at {db} ({redact(self.uri)}): train, evaluate and promote models first "
                "(dvc repro), or point MLFLOW_TRACKING_URI / --tracking-uri at a store"
            )
        if db is None:
            check_reachable(self.uri)
        from mlflow import MlflowClient

        self.client = MlflowClient(self.uri, registry_uri=self.uri)
        self._cache: dict[str, LoadedModel | None] = {}

    def get(self, pattern: str) -> LoadedModel | None:
        """The ``alias`` version of ``libeamsnet-<pattern>``, or None if there is none."""
        if pattern not in self._cache:
            self._cache[pattern] = self._load(pattern)
        return self._cache[pattern]

    def _load(self, pattern: str) -> LoadedModel | None:
        import mlflow.artifacts
        from mlflow.exceptions import MlflowException

        name = registry.model_name(pattern)
        try:
            mv = self.client.get_model_version_by_alias(name, self.alias)
        except MlflowException:
            return None
        # The version's artifact location (file:, mlflow-artifacts:, s3: ...), not a models:/ URI: MLflow
        # resolves models:/ through the process-wide registry URI, whatever this client's store is.
        try:
            source = self.client.get_model_version_download_uri(name, mv.version)
            local = mlflow.artifacts.download_artifacts(artifact_uri=source, tracking_uri=self.uri)
        except MlflowException as e:
            raise PredictError(
                f"models:/{name}/{mv.version} ({self.alias}) in {redact(self.uri)}: its files cannot be read "
                f"({mask(str(e), self.uri).splitlines()[0][:300]})"
            ) from None
        sv = build_serving(Path(local))
        if sv.pattern.name != pattern:
            raise PredictError(f"{name} version {mv.version} holds a {sv.pattern.name} model, not {pattern}")
        run_id = mv.run_id or mv.tags.get("run_id")
        alignment = None
        if run_id:
            try:
                alignment = self.client.get_run(run_id).data.params.get("window.alignment")
            except MlflowException:
                alignment = None
        return LoadedModel(pattern, sv, name, str(mv.version), self.alias, run_id, alignment)

    def registered(self) -> list[str]:
        """``libeamsnet-missing-2-4 (champion v3, champion-simulated v3)`` for every registered model."""
        out = []
        for rm in self.client.search_registered_models(max_results=1000):
            if not rm.name.startswith(registry.PREFIX):
                continue
            aliases = dict(getattr(rm, "aliases", {}) or {})
            shown = ", ".join(f"{a} v{v}" for a, v in sorted(aliases.items())) or "no aliases"
            out.append(f"{rm.name} ({shown})")
        return sorted(out)

    def missing_error(self, patterns: list[str], fallback: bool = True) -> PredictError:
        """``fallback``: the caller has --fallback mmse (predict, not export)."""
        have = self.registered()
        names = ", ".join(registry.model_name(p) for p in patterns)
        listing = "; ".join(have) if have else "nothing"
        return PredictError(
            f"no '{self.alias}' model for pattern(s) {', '.join(patterns)} ({names}) in {redact(self.uri)}; registered: "
            f"{listing}. Train + promote those patterns (add them to params.yaml patterns, dvc repro), pick "
            f"another alias (--alias)"
            + (", or fall back to the MMSE baseline for them (--fallback mmse)" if fallback else "")
        )


class StaticModels:
    """A fixed mapping pattern -> LiBeamsNetServing (or LiBeamsNet + tilt) instead of the registry,
    e.g. freshly trained models; version labels are ``local``."""

    def __init__(self, models: Mapping[str, object], tilt_deg: float = 20.0, label: str = "local"):
        self.uri, self.alias = label, label
        self._m = {}
        for p, m in models.items():
            sv = flavor.serving_from_model(m, tilt_deg) if isinstance(m, LiBeamsNet) else m
            self._m[get_pattern(p).name] = LoadedModel(get_pattern(p).name, sv, label, "0", label)

    def get(self, pattern: str) -> LoadedModel | None:
        return self._m.get(pattern)

    def missing_error(self, patterns: list[str]) -> PredictError:
        return PredictError(f"no model for pattern(s) {', '.join(patterns)}; given: {sorted(self._m) or 'none'}")
