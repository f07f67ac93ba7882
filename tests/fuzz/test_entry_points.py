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


# ---- a download body, a served request, a checkpoint to resume


@pytest.fixture(scope="module")
def akit_www(tmp_path_factory):
    """Three A-KIT runs as a mirror serves them (skips where the real data is absent)."""
    import shutil

    from helpers.paths import SHARED_DATA

    src = SHARED_DATA / "akit" / "Data"
    if not (src / "Trajectory3" / "DVL_trajectory3.csv").is_file():
        pytest.skip(f"shared A-KIT data not found at {src}")
    www = tmp_path_factory.mktemp("www")
    for n in (1, 2, 3):
        shutil.copytree(src / f"Trajectory{n}", www / "Data" / f"Trajectory{n}")
    return www


@given(data=st.data(), as_table=st.booleans())
def test_download_body(box, akit_www, data, as_table):
    """A mirror answers one DVL file with mutated bytes or a mutated table: the download refuses it in
    one line (after one refetch) or, where the mutation still parses, succeeds; never a traceback."""
    import tempfile

    from helpers.httpserver import serve

    served = akit_www / "Data" / "Trajectory2" / "DVL_trajectory2.csv"
    good = served.read_bytes()
    rows = list(csv.reader(io.StringIO(good.decode())))
    served.write_bytes(_csv(mutate_table(rows, data.draw)) if as_table else mutate_bytes(good, data.draw))
    work = Path(tempfile.mkdtemp(dir=box))  # a fresh cache: the verified cache would keep the good copy
    try:
        with serve(akit_www) as srv:
            params = work / "p.yaml"
            akit = {"base_url": srv.url, "train": [1], "val": [2], "test": [3]}
            cfg = {"source": "akit", "cache_dir": str(work / "cache"), "progress": False, "retries": 0, "akit": akit}
            params.write_text(yaml.safe_dump({"download": cfg}))
            run_cli(["download", "--params", str(params), "--out", str(work / "raw")], [served, params], work)
    finally:
        served.write_bytes(good)


@pytest.fixture(scope="module")
def served_model(tmp_path_factory):
    import mlflow.pyfunc

    from helpers.mlflow_store import tiny_model
    from libeamsnet.deploy.serving import Served
    from libeamsnet.mlops import flavor

    path = tmp_path_factory.mktemp("served") / "model"
    flavor.save_model(path, serving=flavor.serving_from_model(tiny_model("missing-2-4"), 20.0))
    return Served("missing-2-4", "1", mlflow.pyfunc.load_model(str(path)))


@pytest.fixture(scope="module")
def request_body() -> bytes:
    """A valid request of two pings for ``served_model``."""
    from libeamsnet.mlops import flavor
    from libeamsnet.patterns import get_pattern

    cols = flavor.input_columns(get_pattern("missing-2-4"))
    x = RNG.normal(0, 0.1, (2, len(cols))).round(4)
    return json.dumps({"dataframe_split": {"columns": cols, "data": x.tolist()}}).encode()


@given(data=st.data())
def test_served_request(served_model, request_body, data):
    """libeamsnet serve's answer to a mutated request body: 200 with strict JSON or 400 with one line."""
    from libeamsnet.deploy.serving import answer

    status, body = answer(served_model, mutate_bytes(request_body, data.draw))
    assert status in (200, 400), (status, body)
    text = json.dumps(body, allow_nan=False)  # strict JSON: NaN would raise here
    if status == 400:
        assert "\n" not in body["error"] and body["error"], text


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A one-epoch training of missing-2-4 on random windows: its folder holds the last.ckpt to mutate."""
    from libeamsnet.cli import main

    d = tmp_path_factory.mktemp("trained")
    win = d / "windows"
    win.mkdir()
    n, rng = 40, np.random.default_rng(1)
    arrays = {
        "acc": rng.normal(size=(n, 3, 100)).astype(np.float32),
        "gyro": rng.normal(size=(n, 3, 100)).astype(np.float32),
        "beams_meas": rng.normal(size=(n, 4)),
        "beams_ref": rng.normal(size=(n, 4)),
        "v": rng.normal(size=(n, 3)),
    }
    for split in ("train", "val"):
        (win / f"{split}.npz").write_bytes(_npz_bytes(arrays))
    params = d / "p.yaml"
    train = {"epochs": 2, "warmup_epochs": 0, "resume": True}
    params.write_text(yaml.safe_dump({"patterns": ["missing-2-4"], "tracking": {"enabled": False}, "train": train}))
    assert main(["train", "--params", str(params), "--windows", str(win), "--out", str(d / "m")]) == 0
    ckpt = next((d / "m").rglob("last.ckpt"))
    return {"params": params, "windows": win, "out": d / "m", "ckpt": ckpt, "good": ckpt.read_bytes()}


@given(data=st.data())
def test_checkpoint_to_resume(trained, data):
    """train.resume on a mutated last.ckpt: refused in one line or resumed, never a traceback."""
    ckpt = trained["ckpt"]
    ckpt.write_bytes(mutate_bytes(trained["good"], data.draw))
    try:
        argv = ["train", "--params", str(trained["params"]), "--windows", str(trained["windows"])]
        run_cli([*argv, "--out", str(trained["out"])], [trained["windows"] / "train.npz"], trained["out"])
    finally:
        ckpt.write_bytes(trained["good"])


@pytest.mark.parametrize("damage", ["drop_state_dict", "rename_a_weight", "epoch_as_text"])
def test_a_checkpoint_that_loads_but_lost_a_part_is_one_line(trained, damage):
    """Found by the long profile: a last.ckpt that unpickles but lost a key or a weight's name ended in
    Lightning's KeyError / RuntimeError tracebacks."""
    import torch

    ckpt = torch.load(io.BytesIO(trained["good"]), map_location="cpu", weights_only=True)
    if damage == "drop_state_dict":
        del ckpt["state_dict"]
    elif damage == "rename_a_weight":
        k = next(iter(ckpt["state_dict"]))
        ckpt["state_dict"]["x" + k] = ckpt["state_dict"].pop(k)
    else:
        ckpt["epoch"] = "one"
    torch.save(ckpt, trained["ckpt"])
    try:
        argv = ["train", "--params", str(trained["params"]), "--windows", str(trained["windows"])]
        rc, err = run_cli([*argv, "--out", str(trained["out"])], [trained["windows"] / "train.npz"], trained["out"])
    finally:
        trained["ckpt"].write_bytes(trained["good"])
    assert rc == 2 and "last.ckpt" in err, err
