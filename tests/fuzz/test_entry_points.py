"""Every entry point that reads a user's file, on random and mutated bytes: exit 0 or 2 with one error
line, never a traceback, never a changed input, never a temp file left (tests/helpers/fuzz.py).

``pytest tests/fuzz`` runs the short ``ci`` profile; ``pytest tests/fuzz --hypothesis-profile=long`` the
long one."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from helpers.fuzz import mutate_arrays, mutate_bytes, mutate_table, run_cli
from helpers.paths import REPO

RNG = np.random.default_rng(0)
N_DVL, RATE = 12, 100


def _recording() -> dict[str, np.ndarray]:
    imu_time = np.arange((N_DVL + 2) * RATE) / RATE
    dvl_time = np.arange(N_DVL) + 0.5
    beams = RNG.normal(0, 1, (N_DVL, 4))
    beams[::3, [1, 3]] = np.nan
    return {
        "imu": RNG.normal(0, 0.1, (len(imu_time), 6)),
        "imu_time": imu_time,
        "beams": beams,
        "dvl_time": dvl_time,
        "attitude": RNG.normal(0, 0.05, (N_DVL, 3)),
    }


def _csv(rows) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue().encode()


def _tables(rec):
    imu = [["time", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]]
    imu += [[repr(t), *map(repr, r)] for t, r in zip(rec["imu_time"], rec["imu"])]
    dvl = [["time", "beam_1", "beam_2", "beam_3", "beam_4"]]
    dvl += [[repr(t), *("" if np.isnan(x) else repr(x) for x in r)] for t, r in zip(rec["dvl_time"], rec["beams"])]
    return imu, dvl


REC = _recording()
IMU_ROWS, DVL_ROWS = _tables(REC)
PARAMS_TEXT = (REPO / "params.yaml").read_bytes()


def _npz_bytes(arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _predict(tmp_path, *inputs: Path, extra=()) -> list[str]:
    argv = ["predict", "--input", str(inputs[0]), "--out", str(tmp_path / "out" / "p.csv"), "--method", "ls"]
    if len(inputs) > 1:
        argv += ["--dvl", str(inputs[1])]
    return [*argv, "--params", str(tmp_path / "none.yaml"), *extra]


@pytest.fixture
def box(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


# ---- params files (every command reads one first)


@given(data=st.data())
def test_params_file(box, data):
    path = box / "params.yaml"
    path.write_bytes(mutate_bytes(PARAMS_TEXT, data.draw))
    run_cli(["synthesize", "--params", str(path), "--raw", str(box / "no-raw"), "--out", str(box / "b")], [path], box)


@given(data=st.data())
def test_params_structure(box, data):
    """A valid YAML file with a section replaced by another type."""
    raw = yaml.safe_load(PARAMS_TEXT)
    section = data.draw(st.sampled_from(sorted(raw)))
    raw[section] = data.draw(st.one_of(st.none(), st.integers(), st.text(max_size=10), st.lists(st.integers())))
    path = box / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    run_cli(["synthesize", "--params", str(path), "--raw", str(box / "no-raw"), "--out", str(box / "b")], [path], box)


# ---- recordings


@given(data=st.data())
def test_recording_npz_arrays(box, data):
    path = box / "rec.npz"
    path.write_bytes(_npz_bytes(mutate_arrays(REC, data.draw)))
    run_cli(_predict(box, path), [path], box)


@given(data=st.data())
def test_recording_npz_bytes(box, data):
    path = box / "rec.npz"
    path.write_bytes(mutate_bytes(_npz_bytes(REC), data.draw))
    run_cli(_predict(box, path), [path], box)


@given(data=st.data(), which=st.sampled_from(["imu", "dvl"]))
def test_recording_csv_tables(box, data, which):
    imu, dvl = box / "imu.csv", box / "dvl.csv"
    imu.write_bytes(_csv(mutate_table(IMU_ROWS, data.draw) if which == "imu" else IMU_ROWS))
    dvl.write_bytes(_csv(mutate_table(DVL_ROWS, data.draw) if which == "dvl" else DVL_ROWS))
    run_cli(_predict(box, imu, dvl), [imu, dvl], box)


@given(data=st.data(), which=st.sampled_from(["imu", "dvl"]))
def test_recording_csv_bytes(box, data, which):
    imu, dvl = box / "imu.csv", box / "dvl.csv"
    imu.write_bytes(mutate_bytes(_csv(IMU_ROWS), data.draw) if which == "imu" else _csv(IMU_ROWS))
    dvl.write_bytes(mutate_bytes(_csv(DVL_ROWS), data.draw) if which == "dvl" else _csv(DVL_ROWS))
    run_cli(_predict(box, imu, dvl), [imu, dvl], box)


# ---- side files: the MMSE prior, the auto rule, the metrics a summary reads


PRIOR = json.dumps({"mean": [1.8, 0.0, 0.0], "cov": [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.01]], "n": 100}).encode()


@given(data=st.data())
def test_prior_json(box, data):
    rec, prior = box / "rec.npz", box / "prior.json"
    rec.write_bytes(_npz_bytes(REC))
    prior.write_bytes(mutate_bytes(PRIOR, data.draw))
    argv = _predict(box, rec)
    argv[argv.index("ls")] = "libeamsnet"
    argv += ["--fallback", "mmse", "--prior", str(prior), "--tracking-uri", f"sqlite:///{box / 'no' / 'store.db'}"]
    run_cli(argv, [rec, prior], box)


RULE = json.dumps({"default": "ekf", "patterns": {"missing-2-4": [{"until_s": 30, "method": "hybrid"}]}}).encode()


@given(data=st.data())
def test_auto_rule_json(box, data):
    rec, rule = box / "rec.npz", box / "rule.json"
    rec.write_bytes(_npz_bytes(REC))
    rule.write_bytes(mutate_bytes(RULE, data.draw))
    run_cli(["predict", "--explain", "--rule", str(rule), "--params", str(box / "none.yaml")], [rec, rule], box)


@given(data=st.data())
def test_summarize_metrics(box, data):
    folder = box / "eval" / "missing-2-4"
    folder.mkdir(parents=True, exist_ok=True)
    good = json.dumps({"pattern": "missing-2-4", "test": {"libeamsnet": {"rmse": 0.1, "vaf": 90.0}}}).encode()
    path = folder / "metrics.json"
    path.write_bytes(mutate_bytes(good, data.draw))
    run_cli(["summarize", "--metrics", str(box / "eval"), "--out", str(box / "s" / "summary"), "--no-png"], [path], box)


# ---- training inputs: windows and a checkpoint to resume


@given(data=st.data())
def test_windows_npz(box, data):
    win = box / "windows"
    win.mkdir(exist_ok=True)
    arrays = {
        "acc": RNG.normal(size=(20, 100, 3)).astype(np.float32),
        "gyro": RNG.normal(size=(20, 100, 3)).astype(np.float32),
        "beams_meas": RNG.normal(size=(20, 4)),
        "beams_ref": RNG.normal(size=(20, 4)),
        "v": RNG.normal(size=(20, 3)),
    }
    for split in ("train", "val"):
        (win / f"{split}.npz").write_bytes(_npz_bytes(mutate_arrays(arrays, data.draw)))
    params = box / "p.yaml"
    params.write_text(
        yaml.safe_dump({"patterns": ["missing-2-4"], "tracking": {"enabled": False}, "train": {"epochs": 1}})
    )
    run_cli(
        [
            "train",
            "--params",
            str(params),
            "--windows",
            str(win),
            "--out",
            str(box / "m"),
            "--metrics",
            str(box / "t.json"),
        ],
        [win / "train.npz", win / "val.npz", params],
        box,
    )
