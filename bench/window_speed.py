"""Benchmark: vectorised windowing of the full-size dataset vs a per-sample Python loop like the
BeamsNet reference code. Writes bench/results/window_speed.json.

Usage: python bench/window_speed.py [--seconds 15900] [--repeats 3]
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from libeamsnet.data.rawdata import from_beamsnet_arrays
from libeamsnet.data.windowing import WindowConfig, make_windows
from libeamsnet.io import write_json


def reference_loop(imu_in: np.ndarray, v: np.ndarray, beams: np.ndarray):
    """The BeamsNet code's loop (BeamsNetV1_Valid.py), one DVL sample at a time."""
    T = 100
    n_win = imu_in.shape[1] // T
    X_acc, X_gyro = np.zeros((n_win, 3, T)), np.zeros((n_win, 3, T))
    Y, Z = np.zeros((n_win, 4)), np.zeros((n_win, 3))
    n = 0
    for t in range(0, imu_in.shape[1] - 1, T):
        X_acc[n] = imu_in[:, t : t + T, 0]
        X_gyro[n] = imu_in[:, t : t + T, 1]
        Y[n] = beams[n]
        Z[n] = v[:, n]
        n += 1
    return X_acc.astype(np.float32), X_gyro.astype(np.float32), Y, Z


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=int, default=15_900, help="DVL samples (= seconds of data)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "window_speed.json"))
    a = p.parse_args()
    rng = np.random.default_rng(0)
    n = a.seconds
    imu_in = rng.normal(size=(3, 100 * n, 2))
    v = rng.normal(size=(3, n))
    beams = rng.normal(size=(n, 4))
    raw = from_beamsnet_arrays(imu_in, v)
    t_vec, (w, _) = best_of(lambda: make_windows(raw, beams, beams, WindowConfig()), a.repeats)
    t_loop, (acc, gyro, _, _) = best_of(lambda: reference_loop(imu_in, v, beams), a.repeats)
    np.testing.assert_array_equal(w["acc"], acc)  # same windows, both ways
    np.testing.assert_array_equal(w["gyro"], gyro)
    res = {
        "imu_samples": 100 * n,
        "dvl_samples": n,
        "repeats": a.repeats,
        "vectorised_s": round(t_vec, 4),
        "reference_loop_s": round(t_loop, 4),
        "speedup": round(t_loop / t_vec, 2),
        "machine": f"{platform.machine()} {platform.processor()}",
    }
    write_json(a.out, res)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
