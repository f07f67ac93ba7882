"""`history`: a network that regresses the missing beams during an outage from what came before it.

Inputs per outage ping k (fix ping k0: the last ping with four beams before the outage): the
available beams measured at k, the beams that dead reckoning from the fixes before k0 with the IMU
since then gives at k (models/dead_reckoning.py: the last full DVL velocities and the IMU since the last fix),
and the time since k0; with ``memoryless: true`` also the pattern's memoryless LiBeamsNet regression
of the missing beams at the ping before k (its forward IMU window ends at t_k: nothing after the ping
enters), so that the network can lean on it when dead reckoning has drifted. Output: the missing beams
= the dead-reckoned ones + an MLP's correction (its last layer starts at zero, so an untrained network
is pure dead reckoning). Trained with Lightning
on outages drawn from the training split (fix every ``fix_every`` pings, ``per_fix`` random
durations up to the longest outage), validated on the same draw from the validation split.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..config import require
from ..data.rawdata import RawSplit
from ..patterns import get_pattern
from ..physics.beams import beam_matrix
from ..physics.rotations import mounting_matrix
from .dead_reckoning import dead_reckoned_beams, mission_history


@dataclass
class HistoryConfig:
    """params.yaml section ``history`` (stage train_history)."""

    lead_s: float = 60.0  # the dead reckoning's line is fitted over this much history before the fix
    max_outage_s: float = 120.0  # training durations: uniform 1..this
    fix_every: int = 2  # a training fix ping every this many pings
    per_fix: int = 8  # durations drawn per fix ping
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    epochs: int = 30
    batch_size: int = 512
    lr: float = 2e-3
    seed: int = 0
    memoryless: bool = False  # the LiBeamsNet regression at the previous ping as an input (models/<pattern>)

    def check(self) -> None:
        require(
            self.lead_s > 0 and self.max_outage_s > 1,
            "lead_s",
            f"lead_s must be > 0 and max_outage_s > 1 s, got {self.lead_s}, {self.max_outage_s}",
        )
        require(
            self.fix_every >= 1 and self.per_fix >= 1,
            "fix_every",
            f"fix_every and per_fix must be >= 1, got {self.fix_every}, {self.per_fix}",
        )
        require(all(h >= 1 for h in self.hidden), "hidden", f"must be layer widths >= 1, got {self.hidden}")
        require(
            self.epochs >= 0 and self.batch_size >= 1 and self.lr > 0,
            "epochs",
            f"epochs >= 0, batch_size >= 1 and lr > 0 expected, got {self.epochs}, {self.batch_size}, {self.lr}",
        )


@dataclass
class Geometry:
    H: np.ndarray  # (4, 3) beam matrix
    R: np.ndarray  # (3, 3) DVL axes in the body
    lever: np.ndarray  # (3,) m
    gravity: float


def features(
    raw: RawSplit,
    beams: np.ndarray,
    fix: np.ndarray,
    query: np.ndarray,
    geo: Geometry,
    lead_s: float,
    histories: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(dead-reckoned beams (Q, 4), seconds since the fix (Q,)) for split-wide ping indices ``fix`` and
    ``query`` (same mission per pair, fix < query). ``histories``: mission -> its mission_history, filled
    as needed (pass one dict for several calls on the same split and beams)."""
    dr, since = np.full((len(query), 4), np.nan), raw.dvl_time[query] - raw.dvl_time[fix]
    histories = {} if histories is None else histories
    for m in np.unique(raw.dvl_mission[query]):
        isel, dsel = raw.imu_mission == m, np.flatnonzero(raw.dvl_mission == m)
        if m not in histories:
            histories[m] = mission_history(
                raw.imu[isel],
                raw.imu_time[isel],
                raw.dvl_time[dsel],
                beams[dsel],
                raw.dvl_attitude[dsel],
                geo.H,
                geo.R,
                geo.lever,
                geo.gravity,
            )
        mh = histories[m]
        rows = np.flatnonzero(raw.dvl_mission[query] == m)
        dr[rows] = dead_reckoned_beams(
            mh, np.searchsorted(dsel, fix[rows]), np.searchsorted(dsel, query[rows]), lead_s, geo.H, geo.R, geo.lever
        )
    return dr, since


def draw_outages(raw: RawSplit, beams: np.ndarray, cfg: HistoryConfig) -> tuple[np.ndarray, np.ndarray]:
    """(fix, query) ping pairs: fixes with four beams and ``lead_s`` of mission before them, queries
    1..max_outage_s later in the same mission (seeded)."""
    rng = np.random.default_rng(cfg.seed)
    t, mission = raw.dvl_time, raw.dvl_mission
    start = {m: t[mission == m].min() for m in np.unique(mission)}
    full = np.isfinite(beams).all(axis=1)
    ok = full & (t - np.array([start[m] for m in mission]) >= cfg.lead_s)
    fixes = np.flatnonzero(ok)[:: cfg.fix_every]
    fix = np.repeat(fixes, cfg.per_fix)
    query = np.searchsorted(t, t[fix] + rng.uniform(1.0, cfg.max_outage_s, len(fix)))
    keep = (query < len(t)) & (mission[np.minimum(query, len(t) - 1)] == mission[fix])
    return fix[keep], query[keep]


def inputs(
    avail: np.ndarray,
    dr: np.ndarray,
    since: np.ndarray,
    max_s: float,
    available: list[int],
    lb: np.ndarray | None = None,
) -> np.ndarray:
    """[available beams, dead-reckoned beams (4), the available beams' innovation against the dead
    reckoning (how far it has drifted where the DVL still sees), since / max_s, log(1 + since)] and,
    with ``lb`` (the memoryless regression of the missing beams; NaN rows = none, taken as the dead
    reckoning), [lb, lb - dead-reckoned missing beams]."""
    innov = avail - dr[:, available]
    cols = [avail, dr, innov, (since / max_s)[:, None], np.log1p(since)[:, None]]
    if lb is not None:
        dr_miss = dr[:, [i for i in range(4) if i not in available]]
        lb = np.where(np.isfinite(lb), lb, dr_miss)
        cols += [lb, lb - dr_miss]
    return np.concatenate(cols, axis=1).astype(np.float32)


def previous_ping_windows(raw: RawSplit, query: np.ndarray, window) -> tuple:
    """(acc, gyro (Q, 3, W) float32, valid (Q,), attitude (Q, 3) or None): the IMU window (data.windowing
    rules, ``window`` a WindowConfig) of the ping before each query ping, in the same mission, and that
    ping's attitude (for a network trained with window.gravity: remove); invalid rows are zeros."""
    from ..data.windowing import gather_windows, window_starts

    W = window.length
    acc, gyro = np.zeros((len(query), 3, W), np.float32), np.zeros((len(query), 3, W), np.float32)
    valid = np.zeros(len(query), dtype=bool)
    prev = np.asarray(query) - 1
    for m in np.unique(raw.dvl_mission[query]):
        isel, dsel = np.flatnonzero(raw.imu_mission == m), np.flatnonzero(raw.dvl_mission == m)
        rows = np.flatnonzero((raw.dvl_mission[query] == m) & (raw.dvl_mission[np.maximum(prev, 0)] == m) & (prev >= 0))
        starts, ok = window_starts(raw.imu_time[isel], raw.dvl_time[dsel], window)
        local = np.searchsorted(dsel, prev[rows])
        good = rows[ok[local]]
        if len(good):
            acc[good], gyro[good] = gather_windows(raw.imu[isel], starts[np.searchsorted(dsel, prev[good])], W)
            valid[good] = True
    att = None if raw.dvl_attitude is None else raw.dvl_attitude[np.maximum(prev, 0)]
    return acc, gyro, valid, att


class HistoryNet(nn.Module):
    """missing beams = dead-reckoned missing beams + since / max_s x MLP(standardised inputs)."""

    def __init__(self, n_avail: int, missing: list[int], hidden=(64, 64), memoryless: bool = False):
        super().__init__()
        n_in = 2 * n_avail + 4 + 2 + 2 * len(missing) * bool(memoryless)
        self.register_buffer("mean", torch.zeros(n_in))
        self.register_buffer("std", torch.ones(n_in))
        self.missing = list(missing)
        layers, width = [], n_in
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        last = nn.Linear(width, len(missing))
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.mlp = nn.Sequential(*layers, last)
        self.n_avail = n_avail

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dr_missing = x[:, self.n_avail : self.n_avail + 4][:, self.missing]
        grown = x[:, 2 * self.n_avail + 4 : 2 * self.n_avail + 5]  # since / max_s: dead reckoning drifts with time,
        return dr_missing + grown * self.mlp((x - self.mean) / self.std)  # so does the room for a correction


@dataclass
class Draw:
    """The outages drawn from one split and what every pattern's dataset takes from them."""

    beams: np.ndarray  # (Q, 4) measured beams at the query pings
    dr: np.ndarray  # (Q, 4) dead-reckoned beams there
    since: np.ndarray  # (Q,) seconds since the fix
    prev_beams: np.ndarray | None = None  # (Q, 4) measured beams at the ping before (cfg.memoryless)
    prev_windows: tuple | None = None  # previous_ping_windows there (cfg.memoryless)


def draw(raw: RawSplit, beams: np.ndarray, geo: Geometry, cfg: HistoryConfig, window=None) -> Draw:
    """Outages of one split (draw_outages) with their dead reckoning: the same for every pattern; with
    ``cfg.memoryless`` (``window``: the WindowConfig the networks were trained with) also what the
    memoryless network needs at the ping before each query."""
    fix, query = draw_outages(raw, beams, cfg)
    d = Draw(beams[query], *features(raw, beams, fix, query, geo, cfg.lead_s))
    if cfg.memoryless:
        from ..data.windowing import WindowConfig

        d.prev_beams = beams[query - 1]
        d.prev_windows = previous_ping_windows(raw, query, window or WindowConfig())
    return d


def memoryless_beams(net, avail_prev: np.ndarray, windows: tuple) -> np.ndarray:
    """(Q, n_missing) the LiBeamsNet ``net``'s missing beams from the previous ping's available beams
    and IMU window; NaN where there is no valid window (or no network)."""
    from .inference import model_acc, predict_missing

    acc, gyro, valid, att = windows
    out = np.full((len(avail_prev), len(net.pattern.missing) if net is not None else 0), np.nan)
    if net is not None and valid.any():
        a = model_acc(net, acc[valid], None if att is None else att[valid])  # window.gravity: remove
        keep = np.isfinite(a).all(axis=(1, 2))
        ok = np.flatnonzero(valid)[keep]
        out[ok] = predict_missing(net, a[keep], gyro[ok], avail_prev[ok].astype(np.float32))
    return out


def dataset(d: Draw, pattern: str, cfg: HistoryConfig, net=None):
    """(inputs (Q, n_in) float32, targets (Q, n_missing) float32) of one pattern from a draw (``net``:
    the pattern's LiBeamsNet, with ``cfg.memoryless``)."""
    x, y, _ = history_dataset(d, pattern, cfg, net)
    return x, y


def history_dataset(d: Draw, pattern: str, cfg: HistoryConfig, net=None):
    """``dataset`` and the mask of the draw's rows it kept (complete inputs and targets)."""
    p = get_pattern(pattern)
    lb = None
    if cfg.memoryless:
        if net is None:
            from ..errors import ConfigError

            raise ConfigError("history", "memoryless", f"is true but there is no LiBeamsNet model of {pattern}")
        lb = memoryless_beams(net, d.prev_beams[:, p.available_idx], d.prev_windows)
    x = inputs(d.beams[:, p.available_idx], d.dr, d.since, cfg.max_outage_s, p.available_idx, lb)
    y = d.beams[:, p.missing_idx].astype(np.float32)
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
    return x[ok], y[ok], ok


def predict_history(
    net: HistoryNet,
    avail: np.ndarray,
    dr: np.ndarray,
    since: np.ndarray,
    pattern: str,
    cfg: HistoryConfig,
    lb: np.ndarray | None = None,
) -> np.ndarray:
    """(Q, n_missing) float64 regressed missing beams (``lb``: memoryless_beams, with cfg.memoryless)."""
    if cfg.memoryless and lb is None:
        lb = np.full((len(avail), len(get_pattern(pattern).missing)), np.nan)  # none: taken as dead reckoning
    x = inputs(avail, dr, since, cfg.max_outage_s, get_pattern(pattern).available_idx, lb if cfg.memoryless else None)
    with torch.inference_mode():
        return net(torch.from_numpy(x)).double().numpy()


def save_history(path, net: HistoryNet, pattern: str, cfg: HistoryConfig, info: dict) -> None:
    """One file per pattern (temp file, then rename): weights, the pattern, the config, the fit's numbers."""
    from dataclasses import asdict

    from ..io import torch_save

    torch_save({"state_dict": net.state_dict(), "pattern": pattern, "config": asdict(cfg), "info": info}, path)


def load_history(path, pattern: str) -> tuple[HistoryNet, HistoryConfig]:
    from ..errors import DataError

    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError) as e:
        raise DataError(path, "file", f"is not a history model of train_history ({type(e).__name__}: {e})") from None
    if not isinstance(d, dict) or d.get("pattern") != pattern:
        raise DataError(
            path,
            "pattern",
            f"expected a history model of {pattern}, got "
            f"{d.get('pattern') if isinstance(d, dict) else type(d).__name__}",
        )
    cfg = HistoryConfig(**d["config"])
    p = get_pattern(pattern)
    net = HistoryNet(len(p.available_idx), p.missing_idx, cfg.hidden, cfg.memoryless)
    net.load_state_dict(d["state_dict"])
    return net.eval(), cfg


def geometry(vehicle: dict, tilt_deg: float) -> Geometry:
    """From data/raw/meta.json's vehicle and the synthesize section's tilt."""
    return Geometry(
        beam_matrix(tilt_deg),
        mounting_matrix(vehicle["dvl_mounting_yaw_deg"]),
        np.asarray(vehicle["dvl_lever_arm_m"], dtype=np.float64),
        float(vehicle["gravity_mps2"]),
    )
