"""DVL beam geometry and the error model of the unit under test (LiBeamsNet paper, eq. 4).

Beam i (1..4) of the Janus "x" layout points at azimuth psi_i = 45 deg + (i-1) * 90 deg and tilt theta
from the vertical; its unit vector in the DVL frame is
    b_i = [cos(psi_i) sin(theta), sin(psi_i) sin(theta), cos(theta)],
so the error-free beam velocities are y = H v with H = [b_1; b_2; b_3; b_4] (4 x 3), and the measured
ones are
    y = H (v (1 + s)) + b + n,   n ~ N(0, sigma^2)
with scale factor s, bias b and white noise n per beam (s and b constant, as in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import require
from ..errors import DataError

# The paper's values; the BeamsNet reference code instead uses noise std 0.042**2 (= 0.001764) and bias
# 0.001 (see docs/deviations.md). `synthesize.preset: beamsnet-code` (or `paper`) replaces the three
# explicit values below; the default `none` uses them as written in params.yaml.
PRESETS = {
    "paper": {"scale_factor": 0.007, "bias": 0.0001, "noise_std": 0.042},
    "beamsnet-code": {"scale_factor": 0.007, "bias": 0.001, "noise_std": 0.042**2},
}


@dataclass
class SynthesizeConfig:
    seed: int = 1
    tilt_deg: float = 20.0
    preset: str = "none"  # none (use the values below) | paper | beamsnet-code
    scale_factor: float = 0.007
    bias: float = 0.0001
    noise_std: float = 0.042

    def check(self) -> None:
        require(0.0 < self.tilt_deg < 90.0, "tilt_deg", f"must be in (0, 90) degrees, got {self.tilt_deg}")
        require(
            self.preset in ("none", *PRESETS), "preset", f"must be one of {['none', *PRESETS]}, got {self.preset!r}"
        )
        require(self.noise_std >= 0.0, "noise_std", f"must be >= 0 m/s, got {self.noise_std}")
        require(
            -0.5 < self.scale_factor < 0.5,
            "scale_factor",
            f"must be a fraction in (-0.5, 0.5), got {self.scale_factor}",
        )
        require(abs(self.bias) < 1.0, "bias", f"must be a beam bias in (-1, 1) m/s, got {self.bias}")
        require(self.noise_std < 1.0, "noise_std", f"must be < 1 m/s (a DVL beam's noise), got {self.noise_std}")

    def values(self) -> dict[str, float]:
        """The error-model values in force: the preset's, or the explicit ones for ``none``."""
        if self.preset == "none":
            return {"scale_factor": self.scale_factor, "bias": self.bias, "noise_std": self.noise_std}
        return dict(PRESETS[self.preset])


ERROR_MODEL_FILE = "error_model.json"  # beside data/beams/*.npz: what they were synthesized with


def error_model(cfg: SynthesizeConfig) -> dict[str, float]:
    """The beam geometry and error model in force (what the synthesize stage records)."""
    return {"tilt_deg": float(cfg.tilt_deg), **{k: float(v) for k, v in cfg.values().items()}}


def check_error_model(recorded: dict | None, cfg: SynthesizeConfig, where: str) -> None:
    """``recorded`` (the beams' own record; None: data from before it was kept) against the synthesize
    section a later stage computes with: a different tilt or error model gives wrong LS / MMSE numbers."""
    for key, want in error_model(cfg).items():
        got = (recorded or {}).get(key, want)
        if not np.isclose(got, want, rtol=1e-12, atol=0.0):
            raise DataError(
                where,
                key,
                f"the beams were synthesized with {key} = {got}, the synthesize section now "
                f"says {want} (rerun synthesize and window: dvc repro, or set it back)",
            )


def beam_matrix(tilt_deg: float = 20.0) -> np.ndarray:
    """The beam geometry H of the Janus "x" layout: beam velocities y = H v.

    Parameters
    ----------
    tilt_deg : float, deg
        Tilt of every beam from the DVL's z axis (the paper's DVL: 20).

    Returns
    -------
    ndarray, shape (4, 3)
        Row i: the unit vector of beam i+1 in the DVL frame, azimuth 45 + 90 i deg. With ``v`` of
        shape (N, 3), m/s in the DVL frame, ``v @ H.T`` are the (N, 4) beam velocities, m/s.
    """
    psi = np.deg2rad(45.0 + 90.0 * np.arange(4))
    th = np.deg2rad(tilt_deg)
    return np.stack([np.cos(psi) * np.sin(th), np.sin(psi) * np.sin(th), np.full(4, np.cos(th))], axis=1)


def least_squares(H: np.ndarray, beams: np.ndarray) -> np.ndarray:
    """The least-squares velocity v = pinv(H) y of each ping (the LS baseline).

    Parameters
    ----------
    H : ndarray, shape (k, 3)
        The rows of ``beam_matrix`` of the k beams in use (k >= 3 for a unique solution).
    beams : ndarray, shape (N, k), m/s
        Those beams' velocities, in the order of H's rows; finite (no NaN handling).

    Returns
    -------
    ndarray, shape (N, 3), m/s
        The velocity in the DVL frame. With k < 3 it is the minimum-norm solution, not the velocity.
    """
    return beams @ np.linalg.pinv(H).T


def synthesize_beams(v: np.ndarray, cfg: SynthesizeConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """v (N, 3) reference DVL velocity -> (beams_ref, beams_meas), each (N, 4)."""
    p = cfg.values()
    H = beam_matrix(cfg.tilt_deg)
    beams_ref = v @ H.T
    noise = rng.standard_normal(beams_ref.shape) * p["noise_std"]
    beams_meas = (v * (1.0 + p["scale_factor"])) @ H.T + p["bias"] + noise
    return beams_ref, beams_meas


def noise_covariance(cfg: SynthesizeConfig, beams: list[int] | None = None) -> np.ndarray:
    """R of the measured beams (0-based indices ``beams``, default all four): sigma^2 I."""
    k = 4 if beams is None else len(beams)
    return np.eye(k) * cfg.values()["noise_std"] ** 2
