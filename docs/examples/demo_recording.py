"""A demo recording for `libeamsnet predict` and a request for `mlflow models serve`, from the pipeline's data.

Usage: python docs/examples/demo_recording.py OUT_DIR   (after `dvc repro`; writes recording.npz, request.json)

recording.npz: the first mission of the test split (data/raw/test.npz + data/beams/test.npz) whose DVL
loses a different subset of beams every 10 pings (fewer on a short mission, so that all 16 subsets
occur), all 16 subsets in turn (NaN = missing beam).
request.json: up to two of its pings that have beams 1 and 3 only and a complete IMU window, in the MLflow
serving input format of the `libeamsnet-missing-2-4` model.
"""

import itertools
import json
import sys
from pathlib import Path

import numpy as np

from libeamsnet.data import rawdata
from libeamsnet.data.windowing import WindowConfig, gather_windows, window_starts
from libeamsnet.deploy import predict
from libeamsnet.mlops import flavor
from libeamsnet.patterns import get_pattern


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    raw = rawdata.load_split("data/raw/test.npz")
    with np.load("data/beams/test.npz") as z:
        rec = predict.recording_from_split(raw, z["beams_meas"])
    subsets = [s for k in range(5) for s in itertools.combinations(range(4), k)]  # all 16, empty first
    run = max(1, min(10, len(rec.beams) // len(subsets)))  # a short test mission still shows every subset
    for i in range(len(rec.beams)):
        present = subsets[(i // run) % len(subsets)]
        rec.beams[i, [b for b in range(4) if b not in present]] = np.nan
    predict.save_recording(rec, out / "recording.npz")

    starts, valid = window_starts(rec.imu_time, rec.dvl_time, WindowConfig())
    rows = np.flatnonzero((~np.isnan(rec.beams) == [True, False, True, False]).all(1) & valid)[:2]
    if len(rows) == 0:  # the mission is too short for a beams-1-and-3 ping with a whole IMU window
        print(f"{out / 'recording.npz'}: {len(rec.beams)} pings; no ping for request.json (mission too short)")
        return
    acc, gyro = gather_windows(rec.imu, starts[rows], 100)
    frame = flavor.input_frame(acc, gyro, rec.beams[np.ix_(rows, [0, 2])], get_pattern("missing-2-4"))
    (out / "request.json").write_text(json.dumps({"dataframe_split": frame.to_dict(orient="split")}))
    print(f"{out / 'recording.npz'}: {len(rec.beams)} pings; {out / 'request.json'}: pings {rows.tolist()}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__.splitlines()[2])
    main(Path(sys.argv[1]))
