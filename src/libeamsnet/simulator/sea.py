"""Random processes of the simulator: band-limited noise, C1 upsampling, and a directional sea (waves)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import DT


def _fast_len(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n."""
    best = 1 << (n - 1).bit_length()
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            m = p35 * (1 << max(0, (-(-n // p35) - 1).bit_length()))
            best = min(best, m)
            p35 *= 3
        p5 *= 5
    return best


def band_noise(rng: np.random.Generator, n: int, rms, f_lo: float, f_hi: float, tilt: float = 0.0) -> np.ndarray:
    """(n, len(rms)) zero-mean noise band-limited to [f_lo, f_hi] Hz (smooth, so differentiable at
    100 Hz), amplitude spectrum ~ f^tilt (tilt -1: the noise is the integral of band-limited white
    noise), each column scaled to exactly its ``rms``. Zero columns cost nothing."""
    rms = np.atleast_1d(np.asarray(rms, dtype=float))
    out = np.zeros((n, len(rms)))
    if n < 4 or not np.any(rms > 0):
        return out
    nf = _fast_len(n)  # FFT sizes with a large prime factor are slow; crop the padding afterwards
    spec = np.fft.rfft(rng.standard_normal((nf, len(rms))), axis=0)
    f = np.fft.rfftfreq(nf, DT)
    spec[(f < f_lo) | (f > f_hi)] = 0.0
    if tilt:
        spec *= np.maximum(f, f_lo)[:, None] ** tilt
    y = np.fft.irfft(spec, nf, axis=0)[:n]
    sd = y.std(axis=0)
    return y * np.where(sd > 0, rms / np.where(sd > 0, sd, 1.0), 0.0)


def upsample_cubic(y: np.ndarray, factor: int, n: int) -> np.ndarray:
    """Catmull-Rom interpolation of samples ``y`` taken at fine indices -factor, 0, factor, 2 factor, ...
    (one extra sample at each end) onto fine indices 0..n-1; value and slope are continuous."""
    j = np.arange(n)
    i = j // factor + 1  # coarse index of the sample at or before fine index j
    tau = (j % factor) / factor
    if y.ndim == 2:
        tau = tau[:, None]
    p0, p1, p2, p3 = y[i - 1], y[i], y[i + 1], y[np.minimum(i + 2, len(y) - 1)]
    return 0.5 * (
        2 * p1 + (p2 - p0) * tau + (2 * p0 - 5 * p1 + 4 * p2 - p3) * tau**2 + (3 * p1 - p0 - 3 * p2 + p3) * tau**3
    )


@dataclass
class Waves:
    """A directional sea as a sum of long-crested components (Pierson-Moskowitz spectrum)."""

    amp: np.ndarray  # m
    omega: np.ndarray  # rad/s
    k: np.ndarray  # rad/m (deep water: omega^2 / g)
    heading: np.ndarray  # rad, direction of travel
    phase: np.ndarray  # rad
    response: np.ndarray  # hull response per component: a hull of length L averages shorter waves out

    @staticmethod
    def draw(
        rng: np.random.Generator, hs: float, period: float, n: int = 16, g: float = 9.81, hull_length: float = 0.0
    ) -> Waves:
        wp = 2 * np.pi / period
        edges = np.linspace(0.7 * wp, 2.5 * wp, n + 1)
        w = edges[:-1] + rng.random(n) * np.diff(edges)  # jittered: no exact repetition period
        spec = 5.0 / 16.0 * hs**2 * wp**4 * w**-5 * np.exp(-1.25 * (wp / w) ** 4)
        amp = np.sqrt(2 * spec * np.diff(edges))
        amp *= hs / 4 / max(np.sqrt(0.5 * np.sum(amp**2)), 1e-12) if hs > 0 else 0.0  # Hs = 4 sigma exactly
        mean_dir = rng.uniform(0, 2 * np.pi)
        k = w**2 / g
        response = np.abs(np.sinc(k * hull_length / (2 * np.pi)))  # |sin(kL/2) / (kL/2)|
        return Waves(amp, w, k, mean_dir + rng.normal(0, np.deg2rad(30), n), rng.uniform(0, 2 * np.pi, n), response)

    def at(self, t, pos_ne, depth, yaw):
        """Orbital velocity (M, 3) NED and the wave slopes along / across the heading at the vehicle."""
        if not np.any(self.amp > 0):
            z = np.zeros(t.shape)
            return np.zeros((len(t), 3)), z, z
        ch, sh = np.cos(self.heading), np.sin(self.heading)
        # phase = omega t - k . x + phase0, one matrix product; decay exp(-k depth): orbital motion
        # fades with depth. exp(-k d + i phase) gives both cos and sin, already attenuated.
        lhs = np.stack([t, pos_ne[:, 0], pos_ne[:, 1], np.ones_like(t)], -1)
        ph = lhs @ np.stack([self.omega, -self.k * ch, -self.k * sh, self.phase])
        z = np.exp(np.outer(-depth, self.k) + 1j * ph)  # (M, n)
        c, s = z.real, z.imag
        aw, ak = self.amp * self.omega * self.response, self.amp * self.k * self.response
        v = np.stack([c @ (aw * ch), c @ (aw * sh), s @ aw], -1)
        sc, ss = s @ (ak * ch), s @ (ak * sh)  # slope components along north / east
        cy, sy = np.cos(yaw), np.sin(yaw)
        return v, cy * sc + sy * ss, -sy * sc + cy * ss  # rotated to along / across the heading
