"""Gravity in body axes from the attitude (NED, z down; the conventions of ``data.frames``): what the
accelerometer of a vehicle at rest reads, and windows with it taken out (``window.gravity: remove``).
Numpy only, so that config checks and the window stage need no scipy."""

from __future__ import annotations

import numpy as np

EARTH_GRAVITY_MPS2 = (9.7, 9.9)  # the range a g setting must lie in (pole 9.83, equator 9.78, plus margin)


def is_earth_gravity(g) -> bool:
    return (
        isinstance(g, (int, float)) and not isinstance(g, bool) and EARTH_GRAVITY_MPS2[0] <= g <= EARTH_GRAVITY_MPS2[1]
    )


def gravity_body(attitude, g: float) -> np.ndarray:
    """(N, 3) roll, pitch, yaw -> (N, 3) the specific force of a vehicle at rest in body axes,
    -C_bn (0, 0, g) = g (sin pitch, -sin roll cos pitch, -cos roll cos pitch) (yaw drops out)."""
    att = np.asarray(attitude, dtype=np.float64)
    roll, pitch = att[:, 0], att[:, 1]
    return g * np.stack([np.sin(pitch), -np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch)], axis=1)


def remove_gravity(acc: np.ndarray, attitude, g: float) -> np.ndarray:
    """(K, 3, W) accelerometer windows minus gravity's projection at each window's ping (``attitude``
    (K, 3)): what is left is the specific force of the motion, without the attitude's share."""
    return (np.asarray(acc) - gravity_body(attitude, g)[:, :, None]).astype(np.float32)
