"""The outage stage's models in the registry: ``libeamsnet-ekf``, ``libeamsnet-hybrid`` and
``libeamsnet-history-<pattern>``, each a segment model (segment_flavor.py), registered with its test
scores and promoted by test VAF with the same rules and guard as the LiBeamsNet models (registry.py).

Scores, from the outage benchmark's test split at its longest duration:

* ``history-<pattern>``: that pattern's cell (VAF, speed RMSE; guard: the MMSE of the same cell);
* ``ekf`` and ``hybrid`` (one model for every pattern, the pattern read from the missing beams): the
  mean over the patterns they cover of the cells' VAF and RMSE, the guard's MMSE the mean over the
  same patterns.
"""

from __future__ import annotations

import math

import numpy as np

from ..evaluation.outage import _seconds
from ..patterns import PATTERN_NAMES
from . import registry
from .promotion_table import format_table
from .segment_flavor import Bundle, bundle_digest, log_segment_model, make_bundle
from .store import store_lock, with_retry

DESCRIPTIONS = {
    "ekf": "The INS/DVL filter with per-beam updates over a recording segment (IMU + beams with NaN); docs/ekf.md",
    "hybrid": "The INS/DVL filter with each missing beam regressed by LiBeamsNet as a pseudo-measurement; docs/ekf.md",
    "history": "The history network of {p}: missing beams from dead reckoning since the last full fix; docs/ekf.md",
}


def bundles(ctx) -> dict[str, Bundle]:
    """{registry key: bundle} from the outage stage's context (evaluation.outage_context.Context)."""
    tilt = float(ctx.filter_cfg.tilt_deg)
    var = {p: s * ctx.pseudo_var[p] for p, s in ctx.hybrid_scale.items() if s is not None}
    out = {"ekf": make_bundle("ekf", tilt, ctx.filter_cfg, ctx.window)}
    if ctx.models:
        out["hybrid"] = make_bundle(
            "hybrid",
            tilt,
            ctx.filter_cfg,
            ctx.window,
            {p: ctx.models[p] for p in var},
            var,
            debias={p: ctx.hybrid_debias.get(p, 0.0) for p in var},
            pseudo_bias={p: ctx.pseudo_var[p] for p in var} if ctx.error_state else None,
            pseudo_tau={p: t for p, t in ctx.hybrid_tau.items() if p in var and t is not None and ctx.error_state},
            adapt={p: ctx.adapt_s for p in var} if ctx.adapt_s > 0 else None,
            pseudo_mse={p: ctx.pseudo_var[p] for p in var} if ctx.adapt_s > 0 else None,
        )
    for p, h in ctx.history.items():
        nets = {p: ctx.models[p]} if h[1].memoryless and p in ctx.models else {}  # its input: the memoryless network
        out[f"history-{p}"] = make_bundle(
            "history", tilt, None, ctx.window, nets, history={p: h}, geometry=ctx.geometry
        )
    return out


def _cell(summary: dict, est: str, pattern: str) -> dict:
    cells = summary.get(est, {}).get(pattern, {})
    return cells[max(cells, key=_seconds)] if cells else {}


def scores(key: str, summary: dict) -> dict:
    est, patterns = (
        ("history", [key.removeprefix("history-")])
        if key.startswith("history-")
        else (key, [p for p in PATTERN_NAMES if p in summary.get(key, {})])
    )
    rows = [(_cell(summary, est, p), _cell(summary, "mmse", p)) for p in patterns]
    rows = [(c, m) for c, m in rows if c.get("rmse") is not None and m.get("rmse") is not None]
    if not rows:
        return {"test_vaf": None, "test_rmse": None, "test_mmse_rmse": None}
    mean = lambda xs: float(np.mean(xs)) if all(x is not None and math.isfinite(x) for x in xs) else None
    return {
        "test_vaf": mean([c.get("vaf") for c, _ in rows]),
        "test_rmse": mean([c["rmse"] for c, _ in rows]),
        "test_mmse_rmse": mean([m["rmse"] for _, m in rows]),
    }


DIGEST_TAG = "bundle_sha256"


def _same(client, name: str, data_source: str, digest: str, sc: dict):
    """An existing version of the same bundle with the same scores, or None."""
    want = {k: registry._vaf_tag(sc.get(k)) for k in ("test_vaf", "test_rmse", "test_mmse_rmse")}
    for v in registry.versions(client, name):
        t = v.tags
        if (
            t.get(DIGEST_TAG) == digest
            and t.get("data_source") == data_source
            and all(t.get(k) == x for k, x in want.items())
        ):
            return v
    return None


def register(side, key: str, bundle: Bundle, summary: dict, data_source: str, params_flat: dict) -> str:
    """Log the bundle into a child run of the side experiment and register it -> the version; a version of
    the same bundle (``bundle_digest``) with the same scores and data source is reused (a rerun of the
    stage adds none)."""
    t = side.tracker
    name = registry.model_name(key)
    sc = scores(key, summary)
    digest = bundle_digest(bundle)
    same = _same(t.client, name, data_source, digest, sc)
    if same is not None:
        return str(same.version)
    desc = DESCRIPTIONS[key.split("-")[0]].format(p=key.removeprefix("history-"))
    run = side.child(f"model {key}", "segment-model", key, params_flat)
    t.log_metrics(run, {k: v for k, v in sc.items() if v is not None})
    t.write(registry.ensure_registered_model, t.client, name, key, desc)
    with store_lock(t.uri), t.active_run(run):
        info = with_retry(log_segment_model, bundle, run_id=run, metadata={"data_source": data_source})
        mv = registry.register_version(run, info.model_uri, key, sc, data_source, "test", client=t.client)
        t.write(t.client.set_model_version_tag, name, str(mv.version), DIGEST_TAG, digest)
    t.finish_run(run)
    return str(mv.version)


def register_and_promote(side, ctx, summary: dict, data_source: str, guard, params_flat: dict) -> list:
    """Every bundle registered and promoted -> the promotion rows (registry.PromotionRow)."""
    keys = []
    for key, b in bundles(ctx).items():
        register(side, key, b, summary, data_source, params_flat)
        keys.append(key)
    rows = registry.promote(keys, data_source, side.tracker.client, split="test", cfg=guard)
    print("promote (outage models):\n" + format_table(rows))
    return rows
