"""Vectorised windowing of the full-size dataset vs a per-sample Python loop like the BeamsNet reference code.

Main figure (bench/harness.py schema): ``make_windows`` seconds per call over ``--repeats`` calls on
``--seconds`` of random 100-Hz IMU data (15,900 s: the paper data's size); ``values``: the reference
loop's seconds and the speed-up (best call of each). Both must give the same windows.
Usage: python bench/window_speed.py [--seconds 15900] [--repeats 3] [--tiny] [--out bench/results/window_speed.json]
"""

import statistics
import sys
import time

import harness
import numpy as np

from libeamsnet.data.rawdata import from_beamsnet_arrays
from libeamsnet.data.windowing import WindowConfig, make_windows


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


def rounds(fn, repeats):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def main(argv=None):
    p = harness.parser("window_speed", __doc__)
    p.add_argument("--seconds", type=int, default=15_900, help="DVL samples (= seconds of data)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    if a.tiny:
        a.seconds, a.repeats = 300, 2
    mach = harness.machine()
    rng = np.random.default_rng(0)
    n = a.seconds
    imu_in = rng.normal(size=(3, 100 * n, 2))
    v = rng.normal(size=(3, n))
    beams = rng.normal(size=(n, 4))
    raw = from_beamsnet_arrays(imu_in, v)
    t_vec, (w, _) = rounds(lambda: make_windows(raw, beams, beams, WindowConfig()), a.repeats)
    t_loop, (acc, gyro, _, _) = rounds(lambda: reference_loop(imu_in, v, beams), a.repeats)
    np.testing.assert_array_equal(w["acc"], acc)  # same windows, both ways
    np.testing.assert_array_equal(w["gyro"], gyro)
    values = {
        "imu_samples": 100 * n,
        "dvl_samples": n,
        "vectorised_best_s": min(t_vec),
        "reference_loop_best_s": min(t_loop),
        "reference_loop_median_s": statistics.median(t_loop),
        "speedup_best": min(t_loop) / min(t_vec),
    }
    harness.write(a.out, harness.record("window_speed", "s", t_vec, target=None, values=values, mach=mach, argv=argv))


if __name__ == "__main__":
    main()
    sys.exit(0)
