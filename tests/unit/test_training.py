"""Training: data module checks, the Lightning training loop, checkpoints/resume, the fast optimizer.

Tiny synthetic window files in tmp_path; the optimizer is the eager fallback except in the test that
checks the compiled kernel, so that the whole file runs in well under a minute on 2 CPU cores.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.data import write_windows
from libeamsnet.config import load_section
from libeamsnet.errors import ConfigError, DataError
from libeamsnet.models.checkpoint import load_model
from libeamsnet.models.config import ModelConfig, TrainConfig
from libeamsnet.models.net import LiBeamsNet
from libeamsnet.models.training import train
from libeamsnet.patterns import ALL_PATTERNS, PATTERN_NAMES, get_pattern

PATTERN = "missing-2-4"
SMALL_MODEL = ModelConfig(hidden=[32, 16])  # same architecture, narrower: fast tests


def cfg(**kw) -> TrainConfig:
    base = dict(epochs=2, progress_bar=False, compile_optimizer=False, lr=1e-3)
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def windows(tmp_path_factory) -> Path:
    return write_windows(tmp_path_factory.mktemp("windows"))


@pytest.fixture(scope="module")
def one_epoch(windows, tmp_path_factory) -> tuple[Path, dict]:
    """One default 1-epoch run, shared by the tests that only need some trained checkpoint."""
    out = tmp_path_factory.mktemp("one_epoch")
    return out, train(PATTERN, SMALL_MODEL, cfg(epochs=1), windows, out)


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_model(path).state_dict()


def no_fit(monkeypatch):
    """Make any Trainer.fit fail loudly: errors must come before the first training step."""
    import lightning.pytorch as pl

    def fit(*a, **k):
        raise AssertionError("Trainer.fit was reached")

    monkeypatch.setattr(pl.Trainer, "fit", fit)


# --- model / module shapes -------------------------------------------------------------------------


@pytest.mark.parametrize("name", PATTERN_NAMES)
def test_output_shape_per_pattern(name):
    p = get_pattern(name)
    acc, gyro = torch.randn(5, 3, 100), torch.randn(5, 3, 100)
    beams = torch.randn(5, len(p.available))
    assert LiBeamsNet(ModelConfig(), p).eval()(acc, gyro, beams).shape == (5, len(p.missing))
    for cfg_ in (ModelConfig(stats=True, skip=True, init="torch"), ModelConfig(skip=True)):
        assert LiBeamsNet(cfg_, p).eval()(acc, gyro, beams).shape == (5, len(p.missing))
    assert len(ALL_PATTERNS) == 10


def test_stats_clip_clips_and_standardises_the_statistics():
    """model.stats_clip: the statistics of the training windows, clipped to their [q, 1 - q] quantiles, come
    out with mean 0 and std 1; a window far outside maps to the clip value; 0 leaves them as computed."""
    from libeamsnet.models.net import window_stats

    p = get_pattern(PATTERN)
    g = torch.Generator().manual_seed(0)
    acc, gyro = torch.randn(200, 3, 100, generator=g), 0.1 * torch.randn(200, 3, 100, generator=g)
    acc[0] *= 50.0  # one window with a huge spread: an outlier of the acc stds
    net = LiBeamsNet(ModelConfig(stats=True, skip=True, stats_clip=0.05), p)
    raw = window_stats(acc, gyro)
    assert torch.equal(net.scaled_stats(raw), raw)  # identity until fitted
    net.set_stats_scaling(acc, gyro)
    z = net.scaled_stats(raw).double()
    assert torch.allclose(z.mean(0), torch.zeros(z.shape[1], dtype=z.dtype), atol=1e-5)
    assert torch.allclose(z.std(0, unbiased=False), torch.ones(z.shape[1], dtype=z.dtype), atol=1e-4)
    far = window_stats(acc[:1] * 100.0, gyro[:1])
    assert torch.allclose(net.scaled_stats(far)[0, 6:9], net.scaled_stats(raw)[0, 6:9])  # both at the clip
    assert net.scaled_stats(raw)[0, 6] == z[:, 6].max().float()
    plain = LiBeamsNet(ModelConfig(stats=True, skip=True), p)
    assert torch.equal(plain.scaled_stats(raw), raw) and "stats_lo" not in plain.state_dict()
    with pytest.raises(ConfigError, match="stats_clip"):
        ModelConfig(stats_clip=0.05).check()  # needs the statistics branch


def test_stats_log_takes_the_log_of_the_stds_and_standardises_without_clipping():
    """model.stats_log: columns 6-11 become log(std) (the other 30 statistics unchanged), all 36
    standardised on the fitting windows; a window far outside their range is not clipped."""
    from libeamsnet.models.net import LOG_EPS, window_stats

    p = get_pattern(PATTERN)
    g = torch.Generator().manual_seed(1)
    acc, gyro = torch.randn(200, 3, 100, generator=g), 0.1 * torch.randn(200, 3, 100, generator=g)
    raw, logged = window_stats(acc, gyro), window_stats(acc, gyro, log_std=True)
    torch.testing.assert_close(logged[:, 6:12], torch.log(raw[:, 6:12] + LOG_EPS))
    assert torch.equal(logged[:, :6], raw[:, :6]) and torch.equal(logged[:, 12:], raw[:, 12:])
    net = LiBeamsNet(ModelConfig(stats=True, skip=True, stats_log=True), p)
    net.set_stats_scaling(acc, gyro)
    z = net.scaled_stats(logged).double()
    assert torch.allclose(z.mean(0), torch.zeros(z.shape[1], dtype=z.dtype), atol=1e-5)
    assert torch.allclose(z.std(0, unbiased=False), torch.ones(z.shape[1], dtype=z.dtype), atol=1e-4)
    far = net.scaled_stats(window_stats(acc[:1] * 100.0, gyro[:1], log_std=True))
    assert (far[0, 6:9] > z[:, 6:9].max(0).values.float() + 1.0).all()  # extrapolated, not clipped
    with pytest.raises(ConfigError, match="stats_log"):
        ModelConfig(stats_log=True).check()  # needs the statistics branch


@pytest.mark.parametrize("scaling", [{"stats_clip": 0.05}, {"stats_log": True}], ids=["clip", "log"])
def test_a_network_trained_with_scaled_stats_keeps_its_scaling(windows, tmp_path, scaling):
    model = ModelConfig(hidden=[32, 16], normalize=True, stats=True, skip=True, **scaling)
    train(PATTERN, model, cfg(epochs=1, skip_init="ridge"), windows, tmp_path / "m")
    net = load_model(tmp_path / "m" / "model.ckpt", PATTERN)
    from libeamsnet.data.datamodule import load_window_tensors as load_windows

    tr = load_windows(windows / "train.npz", 100)
    ref = LiBeamsNet(model, get_pattern(PATTERN))
    ref.load_state_dict(net.state_dict())
    ref.set_stats_scaling(tr["acc"], tr["gyro"])  # refitted on the training split: what training stored
    for k in ("stats_lo", "stats_hi", "stats_mean", "stats_std"):
        if model.stats_clip or k in ("stats_mean", "stats_std"):  # stats_log alone: no clip, bounds at +-inf
            assert torch.isfinite(getattr(net, k)).all()
        torch.testing.assert_close(getattr(net, k), getattr(ref, k))


def test_refit_skip_solves_the_ridge_of_the_mlp_residual():
    """ridge_init.refit_skip: the skip path becomes the closed-form ridge of (targets - the MLP's part of
    the output) on the skip inputs; every other weight is kept."""
    from libeamsnet.models.ridge_init import refit_skip, skip_inputs

    p = get_pattern(PATTERN)
    torch.manual_seed(0)
    net = LiBeamsNet(ModelConfig(hidden=[16, 8], stats=True, skip=True, init="torch", stats_log=True, dropout=0.5), p)
    g = torch.Generator().manual_seed(3)
    acc, gyro = torch.randn(300, 3, 100, generator=g), torch.randn(300, 3, 100, generator=g)
    beams, y = torch.randn(300, 2, generator=g), torch.randn(300, 2, generator=g)
    net.set_stats_scaling(acc, gyro)
    net.eval()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with torch.no_grad():
        x = skip_inputs(net, acc, gyro, beams).double().numpy()
        rest = (net(acc, gyro, beams) - net.skip(skip_inputs(net, acc, gyro, beams))).double().numpy()
    net.train()  # refit_skip must switch dropout off itself
    refit_skip(net, (acc, gyro, beams, y), alpha=0.1)
    xc, r = x - x.mean(0), y.double().numpy() - rest
    coef = np.linalg.solve(xc.T @ xc + 0.1 * len(x) * np.eye(x.shape[1]), xc.T @ (r - r.mean(0)))
    b = r.mean(0) - x.mean(0) @ coef
    np.testing.assert_allclose(net.skip.weight.detach().double().numpy(), coef.T, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(net.skip.bias.detach().double().numpy(), b, rtol=1e-4, atol=1e-6)
    assert all(torch.equal(v, before[k]) for k, v in net.state_dict().items() if not k.startswith("skip."))
    with torch.no_grad():  # the whole forward: the MLP's part plus the refitted linear path
        np.testing.assert_allclose(net(acc, gyro, beams).double().numpy(), rest + x @ coef + b, rtol=1e-4, atol=1e-5)


def test_train_refit_skip_refits_the_best_weights_on_train_and_val(windows, tmp_path):
    """train.refit_skip: model.ckpt is the run without it, its skip path refitted on train + val at the
    ridge start's strength (metrics ridge_alpha); needs the ridge start."""
    from libeamsnet.data.datamodule import load_window_tensors as load_windows
    from libeamsnet.models.ridge_init import refit_skip

    model = ModelConfig(hidden=[32, 16], normalize=True, stats=True, skip=True, init="torch")
    plain = train(PATTERN, model, cfg(epochs=4, skip_init="ridge"), windows, tmp_path / "plain")
    refit = train(PATTERN, model, cfg(epochs=4, skip_init="ridge", refit_skip=True), windows, tmp_path / "refit")
    assert plain["ridge_alpha"] == refit["ridge_alpha"] and plain["best_epoch"] == refit["best_epoch"]
    assert (
        0 < plain["best_epoch"] < plain["epochs_run"]
    )  # the best weights are not the last: which one is refitted shows
    assert refit["refit_skip"] == 1 and "refit_skip" not in plain
    net, got = (
        load_model(tmp_path / "plain" / "model.ckpt", PATTERN),
        load_model(tmp_path / "refit" / "model.ckpt", PATTERN),
    )
    p = get_pattern(PATTERN)
    tr, va = load_windows(windows / "train.npz", 100), load_windows(windows / "val.npz", 100)
    both = {k: torch.cat([torch.as_tensor(tr[k]), torch.as_tensor(va[k])]) for k in ("acc", "gyro", "beams_meas")}
    refit_skip(
        net,
        (both["acc"], both["gyro"], both["beams_meas"][:, p.available_idx], both["beams_meas"][:, p.missing_idx]),
        plain["ridge_alpha"],
    )
    for k, v in got.state_dict().items():
        torch.testing.assert_close(v, net.state_dict()[k], rtol=1e-5, atol=1e-6)
    assert not torch.equal(got.skip.weight, load_model(tmp_path / "plain" / "model.ckpt", PATTERN).skip.weight)
    assert got.train_hp["refit_skip"] is True and net.train_hp["refit_skip"] is False
    # the checkpoint keeps the network as fitted without val: exactly the plain run's weights
    held, plain_net = (
        load_model(tmp_path / "refit" / "model.ckpt", PATTERN, held_out=True),
        load_model(tmp_path / "plain" / "model.ckpt", PATTERN),
    )
    assert got.refitted and held.refitted and not plain_net.refitted
    for k, v in held.state_dict().items():
        torch.testing.assert_close(v, plain_net.state_dict()[k], rtol=1e-5, atol=1e-6)
    assert torch.equal(
        load_model(tmp_path / "plain" / "model.ckpt", PATTERN, held_out=True).skip.weight, plain_net.skip.weight
    )  # nothing refitted: held_out is the same network
    # a run resumed with the refit on (it acts after fit) ends as the uninterrupted refitted run
    train(PATTERN, model, cfg(epochs=2, skip_init="ridge"), windows, tmp_path / "resumed")
    train(PATTERN, model, cfg(epochs=4, skip_init="ridge", refit_skip=True, resume=True), windows, tmp_path / "resumed")
    again = load_model(tmp_path / "resumed" / "model.ckpt", PATTERN).state_dict()
    for k, v in got.state_dict().items():
        torch.testing.assert_close(v, again[k], rtol=1e-5, atol=1e-6)
    again_held = load_model(tmp_path / "resumed" / "model.ckpt", PATTERN, held_out=True).state_dict()
    for k, v in plain_net.state_dict().items():  # the resumed refit keeps the train-only skip path too
        torch.testing.assert_close(v, again_held[k], rtol=1e-5, atol=1e-6)
    # a refitted checkpoint without the held-out weights (written before they were kept) is refused there
    from libeamsnet.io import torch_save
    from libeamsnet.models.checkpoint import HELD_OUT_KEY

    legacy = torch.load(tmp_path / "refit" / "model.ckpt", weights_only=True)
    del legacy[HELD_OUT_KEY]
    torch_save(legacy, tmp_path / "legacy.ckpt")
    assert load_model(tmp_path / "legacy.ckpt", PATTERN).refitted
    with pytest.raises(DataError, match=HELD_OUT_KEY):
        load_model(tmp_path / "legacy.ckpt", PATTERN, held_out=True)
    with pytest.raises(ConfigError, match="refit_skip"):
        cfg(refit_skip=True).check()  # skip_init default: no ridge strength to refit with


def stack_history(path, pattern=PATTERN) -> list[dict]:
    return torch.load(path, weights_only=True)["libeamsnet_stack"]["history"][pattern]


# --- training outputs -----------------------------------------------------------------------------


def test_train_writes_checkpoints_and_metrics(windows, tmp_path):
    out = tmp_path / "m"
    metrics = train(PATTERN, SMALL_MODEL, cfg(epochs=3), windows, out)
    assert {p.name for p in out.iterdir()} >= {"model.ckpt", "last.ckpt", "train_metrics.json"}
    on_disk = json.loads((out / "train_metrics.json").read_text())
    assert on_disk == metrics
    assert metrics["pattern"] == PATTERN and metrics["n_train"] == 200 and metrics["n_val"] == 60
    assert metrics["epochs_run"] == 3 and metrics["samples_per_s"] > 0
    assert np.isfinite(metrics["best_val_loss"]) and np.isfinite(metrics["train_loss"])
    hist = stack_history(out / "last.ckpt")
    assert hist == torch.load(out / "model.ckpt", weights_only=True)["libeamsnet_history"]
    assert hist[-1]["val_loss"] < hist[0]["val_loss"]  # it learns something
    assert {"lr", "grad_norm", "dead_fraction"} <= set(hist[-1]) and len(hist[-1]["dead_fraction"]) == 2
    assert metrics["best_val_loss"] == min(h["val_loss"] for h in hist)
    # model.ckpt holds the best epoch's weights: its validation loss is best_val_loss
    from libeamsnet.data.datamodule import load_window_tensors as load_windows

    val = load_windows(windows / "val.npz", 100)
    p = get_pattern(PATTERN)
    model = load_model(out / "model.ckpt", PATTERN)
    with torch.no_grad():
        pred = model(val["acc"], val["gyro"], val["beams_meas"][:, p.available_idx])
    mse = float(((pred - val["beams_meas"][:, p.missing_idx]) ** 2).mean())
    assert mse == pytest.approx(metrics["best_val_loss"], rel=1e-5)
    assert not model.training


def test_reference_target_differs(windows, tmp_path, one_epoch):
    m = train(PATTERN, SMALL_MODEL, cfg(epochs=1, target="reference"), windows, tmp_path / "r")
    assert m["best_val_loss"] != one_epoch[1]["best_val_loss"]


def test_resume_accepts_a_checkpoint_that_predates_new_options(tmp_path):
    """A last.ckpt written before an option existed (its key absent) resumes when the option is at its
    default; a real difference is still refused."""
    from dataclasses import asdict

    from libeamsnet.models.resume import check_resume

    model, train_cfg = asdict(SMALL_MODEL), asdict(cfg(epochs=2))
    old = {
        "patterns": [PATTERN],
        "model": {k: v for k, v in model.items() if k != "stats_log"},
        "train": {k: v for k, v in train_cfg.items() if k != "refit_skip"},
    }
    lightning_keys = {"state_dict": {}, "epoch": 1, "global_step": 2, "pytorch-lightning_version": "2.6.0"}
    lightning_keys |= {"loops": {}, "optimizer_states": [], "lr_schedulers": []}  # what every checkpoint has
    torch.save({**lightning_keys, "hyper_parameters": old}, tmp_path / "last.ckpt")
    check_resume(tmp_path / "last.ckpt", [PATTERN], model, train_cfg)  # no error
    with pytest.raises(ConfigError, match="stats_log"):
        check_resume(tmp_path / "last.ckpt", [PATTERN], {**model, "stats_log": True}, train_cfg)


def test_resume_continues_from_last_checkpoint(windows, tmp_path):
    out = tmp_path / "run"
    first = train(PATTERN, SMALL_MODEL, cfg(epochs=2), windows, out)
    assert first["epochs_run"] == 2
    resumed = train(PATTERN, SMALL_MODEL, cfg(epochs=4, resume=True), windows, out)
    assert resumed["resumed_from_epoch"] == 2 and resumed["epochs_this_run"] == 2 and resumed["epochs_run"] == 4
    ckpt = torch.load(out / "last.ckpt", weights_only=True)
    assert [h["epoch"] for h in ckpt["libeamsnet_stack"]["history"][PATTERN]] == [1, 2, 3, 4]
    assert ckpt["epoch"] == 3  # Lightning's 0-based counter of the last finished epoch
    # ... and it is the same run as an uninterrupted one (shuffling and dropout depend on seed+epoch)
    straight = tmp_path / "straight"
    train(PATTERN, SMALL_MODEL, cfg(epochs=4), windows, straight)
    a, b = weights(out / "last.ckpt"), weights(straight / "last.ckpt")
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    # resuming a finished run trains nothing and keeps the metrics
    again = train(PATTERN, SMALL_MODEL, cfg(epochs=4, resume=True), windows, out)
    assert again["epochs_this_run"] == 0 and again["epochs_run"] == 4
    assert again["best_val_loss"] == resumed["best_val_loss"]


def test_same_seed_same_weights_and_chunking_changes_nothing(windows, tmp_path, one_epoch):
    runs = {"b": cfg(epochs=1), "k1": cfg(epochs=1, steps_per_batch=1), "seed1": cfg(epochs=1, seed=1)}
    for name, c in runs.items():
        train(PATTERN, SMALL_MODEL, c, windows, tmp_path / name)
    w = {name: weights(tmp_path / name / "last.ckpt") for name in runs}
    w["a"] = weights(one_epoch[0] / "last.ckpt")
    assert all(torch.equal(w["a"][k], w["b"][k]) for k in w["a"])
    # steps_per_batch only regroups the same minibatches into Lightning batches
    assert all(torch.allclose(w["a"][k], w["k1"][k], atol=1e-6) for k in w["a"])
    assert not torch.equal(w["a"]["conv.weight"], w["seed1"]["conv.weight"])


def test_other_optimizers_and_sparse_validation(tmp_path):
    d = write_windows(tmp_path / "w", n_train=64, n_val=16)
    for name in ("adam", "adamw", "sgd"):
        m = train(PATTERN, SMALL_MODEL, cfg(epochs=1, optimizer=name), d, tmp_path / name)
        assert np.isfinite(m["best_val_loss"]), name
    m = train(PATTERN, SMALL_MODEL, cfg(epochs=3, val_every=2), d, tmp_path / "val2")
    hist = stack_history(tmp_path / "val2" / "last.ckpt")
    assert [h["val_loss"] is not None for h in hist] == [False, True, False]
    assert m["best_epoch"] == 2 and m["epochs_run"] == 3


def test_divergence_is_a_clean_error(tmp_path):
    from libeamsnet.errors import LibeamsnetError

    d = write_windows(tmp_path / "w", n_train=64, n_val=16)
    with pytest.raises(LibeamsnetError, match="training loss became (nan|inf).*lower train.lr"):
        train(PATTERN, SMALL_MODEL, cfg(epochs=1, optimizer="sgd", lr=1e12), d, tmp_path / "o")


# --- checkpoints ----------------------------------------------------------------------------------


def test_load_model_rejects_other_pattern_and_bad_files(windows, tmp_path, one_epoch):
    out = one_epoch[0]
    with pytest.raises(DataError, match=r"missing-2-4.*missing-1-3|missing-1-3.*missing-2-4") as e:
        load_model(out / "model.ckpt", expected_pattern="missing-1-3")
    assert "model.ckpt" in str(e.value)
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="cannot be read"):
        load_model(bad)
    with pytest.raises(DataError, match="does not exist"):
        load_model(tmp_path / "nope.ckpt")
    # resuming into a folder that holds another pattern's run is refused before training
    with pytest.raises(ConfigError, match="patterns: \\['missing-2-4'\\] in the checkpoint, \\['missing-1-3'\\] now"):
        train("missing-1-3", SMALL_MODEL, cfg(resume=True), windows, out)


# --- bad inputs fail before any training step -----------------------------------------------------


def test_unknown_pattern(windows, tmp_path, monkeypatch):
    no_fit(monkeypatch)
    with pytest.raises(ConfigError, match="missing-5") as e:
        train("missing-5", SMALL_MODEL, cfg(), windows, tmp_path / "o")
    assert all(n in str(e.value) for n in PATTERN_NAMES)


def test_window_length_mismatch(tmp_path, monkeypatch):
    d = write_windows(tmp_path / "w50", n_train=20, n_val=10, window=50)
    no_fit(monkeypatch)
    with pytest.raises(DataError, match=r"train\.npz: acc: expected shape \(N, 3, 100\).*got \(20, 3, 50\)"):
        train(PATTERN, SMALL_MODEL, cfg(), d, tmp_path / "o")


def _nan_gyro(split, arrays):
    if split == "val":
        arrays["gyro"][3, 1, 7] = np.nan


def _short_beams(split, arrays):
    if split == "train":
        arrays["beams_meas"] = arrays["beams_meas"][:-1]


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (_nan_gyro, r"val\.npz: gyro: holds 1 NaN/inf values \(first in row 3\)"),
        (_short_beams, r"train\.npz: beams_meas: expected shape \(N, 4\) with N=20"),
    ],
)
def test_bad_window_arrays_fail_before_training(tmp_path, monkeypatch, corrupt, message):
    d = write_windows(tmp_path / "bad", n_train=20, n_val=10, corrupt=corrupt)
    no_fit(monkeypatch)
    with pytest.raises(DataError, match=message):
        train(PATTERN, SMALL_MODEL, cfg(), d, tmp_path / "o")


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("lr", 0, "lr: must be a positive number"),
        ("lr", -0.1, "lr: must be a positive number"),
        ("batch_size", 0, "batch_size: must be >= 1"),
        ("epochs", 0, "epochs: must be >= 1"),
        ("optimizer", "adagrad", "optimizer: must be one of"),
        ("target", "truth", "target: must be one of"),
        ("accelerator", "quantum", "accelerator: must be one of"),
        ("precision", "8-bit", "precision: must be one of"),
    ],
)
def test_bad_train_config(windows, tmp_path, monkeypatch, field, value, message):
    params = tmp_path / "params.yaml"
    params.write_text(f"model:\n  hidden: [32, 16]\ntrain:\n  {field}: {value}\n")
    with pytest.raises(ConfigError, match=message) as e:
        load_section("train", params)
    assert "params.yaml [train]" in str(e.value)
    no_fit(monkeypatch)
    with pytest.raises(ConfigError, match=message):
        train(PATTERN, SMALL_MODEL, TrainConfig(**{field: value}), windows, tmp_path / "o")


# --- the optimizer ----------------------------------------------------------------------------------


@pytest.mark.parametrize("compiled, weight_decay", [(False, 0.0), (False, 0.01), (True, 0.0)])
def test_fast_rmsprop_matches_torch(compiled, weight_decay):
    from libeamsnet.models.components.optimizers import FastRMSprop

    torch.manual_seed(0)
    ref = LiBeamsNet(ModelConfig(), get_pattern(PATTERN))
    fast = LiBeamsNet(ModelConfig(), get_pattern(PATTERN))
    fast.load_state_dict(ref.state_dict())
    opt_ref = torch.optim.RMSprop(ref.parameters(), lr=0.01, weight_decay=weight_decay)
    opt_fast = FastRMSprop(fast.parameters(), lr=0.01, weight_decay=weight_decay, compile=compiled)
    for step in range(5):
        for p_ref, p_fast in zip(ref.parameters(), fast.parameters()):
            g = torch.randn_like(p_ref) * 10 ** (step - 3)  # also tiny and large gradients
            p_ref.grad, p_fast.grad = g.clone(), g.clone()
        opt_ref.step()
        opt_fast.step()
    assert opt_fast.use_compile == compiled  # no silent fallback in the compiled case
    for (name, a), b in zip(ref.named_parameters(), fast.parameters()):
        assert torch.allclose(a, b, rtol=1e-6, atol=1e-7), name
    # same state layout: the fast optimizer's state restores into torch's RMSprop
    torch.optim.RMSprop(ref.parameters(), lr=0.01).load_state_dict(opt_fast.state_dict())
    sq_ref = opt_ref.state[next(ref.parameters())]["square_avg"]
    sq_fast = opt_fast.state[next(fast.parameters())]["square_avg"]
    assert torch.allclose(sq_ref, sq_fast, rtol=1e-6)


@pytest.mark.parametrize("compiled", [False, True])
def test_fast_rmsprop_flushes_subnormal_running_averages(compiled):
    """A weight whose gradient stays 0 (a dead unit) must not leave its square_avg in the subnormal
    range (slow arithmetic); the update of every weight stays torch's to float precision."""
    from libeamsnet.models.components.optimizers import FastRMSprop

    torch.manual_seed(0)
    w_ref, w_fast = torch.nn.Parameter(torch.randn(1000)), torch.nn.Parameter(torch.zeros(1000))
    w_fast.data.copy_(w_ref.data)
    opt_ref = torch.optim.RMSprop([w_ref], lr=0.01)
    opt_fast = FastRMSprop([w_fast], lr=0.01, compile=compiled)
    g = torch.randn(1000)
    g[:500] = 0.0  # half the weights are "dead"
    for opt, w in ((opt_ref, w_ref), (opt_fast, w_fast)):
        w.grad = g.clone()
        opt.step()
        opt.state[w]["square_avg"][:500] = 1e-39  # subnormal float32, as after ~9,000 steps of decay
        for _ in range(3):
            w.grad = g.clone()
            opt.step()
    assert opt_fast.use_compile == compiled
    sq_ref, sq_fast = opt_ref.state[w_ref]["square_avg"], opt_fast.state[w_fast]["square_avg"]
    assert bool((sq_ref[:500] > 0).all()) and float(sq_ref[:500].max()) < 1.18e-38  # torch keeps subnormals
    assert bool((sq_fast[:500] == 0).all())  # flushed
    assert torch.allclose(sq_fast[500:], sq_ref[500:], rtol=1e-6)
    assert torch.allclose(w_fast, w_ref, rtol=1e-6, atol=1e-7)  # same parameters


def test_every_minibatch_is_one_optimizer_step_for_lightning(windows, tmp_path):
    """Each minibatch of a chunk is one step of Lightning's public LightningOptimizer.step: global_step
    counts them, which ModelCheckpoint and the loggers rely on."""
    out = tmp_path / "steps"
    train(PATTERN, SMALL_MODEL, cfg(epochs=2, steps_per_batch=3), windows, out)
    ckpt = torch.load(out / "last.ckpt", weights_only=True)
    steps_per_epoch = -(-200 // cfg().batch_size)  # 200 training windows
    assert ckpt["global_step"] == 2 * steps_per_epoch


def test_fast_dropout_statistics():
    from libeamsnet.models.components.dropout import FastDropout

    torch.manual_seed(0)
    d = FastDropout(0.2)
    y = d(torch.ones(200_000))
    kept = y != 0
    assert abs(kept.float().mean().item() - 0.8) < 0.005
    assert torch.allclose(y[kept], torch.full_like(y[kept], 1 / 0.8))
    assert torch.equal(d.eval()(torch.ones(10)), torch.ones(10))


# --- the entry point ------------------------------------------------------------------------------


def test_pipeline_cli(windows, tmp_path, capsys, monkeypatch):
    from libeamsnet.cli import command_main
    from libeamsnet.cli.common import run as cli_run

    params = tmp_path / "params.yaml"
    params.write_text(
        "model:\n  hidden: [32, 16]\ntrain:\n  epochs: 3\n  progress_bar: false\n"
        "  compile_optimizer: false\ntracking:\n  enabled: false\n"
    )
    out = tmp_path / "models"

    def run(*argv):  # the script's __main__: errors -> one line on stderr, exit code 2
        return cli_run(command_main("train"), list(argv))

    rc = run(
        "--pattern",
        PATTERN,
        "--pattern",
        "missing-1-2-3",
        "--params",
        str(params),
        "--set",
        "train.epochs=1",
        "--windows",
        str(windows),
        "--out",
        str(out),
        "--metrics",
        str(tmp_path / "train.json"),
    )
    metrics = json.loads((tmp_path / "train.json").read_text())
    assert rc == 0 and set(metrics) == {PATTERN, "missing-1-2-3"} and metrics[PATTERN]["epochs_run"] == 1
    assert all(isinstance(v, (int, float)) for m in metrics.values() for v in m.values())  # DVC metrics: numbers
    assert (out / PATTERN / "model.ckpt").is_file() and (out / "stack" / "last.ckpt").is_file()
    from libeamsnet.models.checkpoint import read_checkpoint  # the stack's last.ckpt, one network out of it

    for p in (PATTERN, "missing-1-2-3"):  # 1 epoch, no ridge start: best == last
        solo, stacked = read_checkpoint(out / p / "model.ckpt", p), read_checkpoint(out / "stack" / "last.ckpt", p)
        assert stacked["state_dict"].keys() == solo["state_dict"].keys()
        for k, t in solo["state_dict"].items():
            assert torch.equal(stacked["state_dict"][k], t), k
    assert json.loads((out / PATTERN / "mlflow_run.json").read_text())["enabled"] is False
    capsys.readouterr()
    rc = run("--pattern", "missing-9", "--params", str(params), "--windows", str(windows), "--out", str(out))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "missing-9" in err and "missing-1-2-3" in err
    rc = run(
        "--pattern",
        PATTERN,
        "--params",
        str(params),
        "--set",
        "train.lr=0",
        "--windows",
        str(windows),
        "--out",
        str(out),
    )
    assert rc == 2 and "lr: must be a positive number" in capsys.readouterr().err
    # a typo in --windows, or a tracking store that is down: refused before the trained networks are removed
    rc = run("--pattern", PATTERN, "--params", str(params), "--windows", str(tmp_path / "nope"), "--out", str(out))
    assert rc == 2 and "nope/train.npz: file: does not exist" in capsys.readouterr().err
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9/")  # (the test session's own store is set there)
    rc = run(
        "--pattern",
        PATTERN,
        "--params",
        str(params),
        "--windows",
        str(windows),
        "--out",
        str(out),
        "--set",
        "tracking.enabled=true",
    )
    assert rc == 2 and "not reachable" in capsys.readouterr().err
    assert (out / PATTERN / "model.ckpt").is_file() and (out / "missing-1-2-3" / "model.ckpt").is_file()


def test_a_log_gets_one_line_per_epoch_and_no_bar_or_lightning_notes(windows, tmp_path, capfd, caplog):
    """Not a terminal (CI, `dvc repro > log`): no progress-bar redraws, no GPU/TPU lines or tips."""
    if importlib.util.find_spec("pytorch_lightning"):  # installed beside lightning by MLflow/Optuna extras:
        importlib.import_module("pytorch_lightning")  # its import renames Lightning's shared rank-zero logger
    train(PATTERN, SMALL_MODEL, cfg(epochs=2, progress_bar=True), windows, tmp_path / "o")
    fd = capfd.readouterr()
    text = fd.out + fd.err + caplog.text
    assert [ln.split(":")[0] for ln in text.splitlines() if ln.startswith("epoch ")] == ["epoch 1/2", "epoch 2/2"]
    assert "\r" not in text and "it/s" not in text
    assert "GPU available" not in text and "Tip" not in text


def test_resume_refuses_other_windows_and_a_longer_schedule(windows, tmp_path):
    """A last.ckpt of a run on other window files, or of a cosine schedule of another length, would not
    continue the run asked for: refused (the resume once 'continued' a finished run on regenerated data)."""
    import shutil

    out = tmp_path / "run"
    train(PATTERN, SMALL_MODEL, cfg(epochs=2), windows, out)
    other = tmp_path / "other_windows"
    shutil.copytree(windows, other)
    z = dict(np.load(other / "val.npz"))
    z["v"] = z["v"] + np.float32(0.01)
    np.savez(other / "val.npz", **z)
    with pytest.raises(ConfigError, match=r"data: the checkpoint was trained on other windows \(val.npz differ\)"):
        train(PATTERN, SMALL_MODEL, cfg(epochs=4, resume=True), other, out)
    train(PATTERN, SMALL_MODEL, cfg(epochs=2, scheduler="cosine"), windows, tmp_path / "cos")
    with pytest.raises(ConfigError, match=r"train.epochs: 2 in the checkpoint, 4 now"):
        train(PATTERN, SMALL_MODEL, cfg(epochs=4, scheduler="cosine", resume=True), windows, tmp_path / "cos")


def test_a_run_ended_by_early_stopping_resumes_without_another_epoch(windows, tmp_path):
    out = tmp_path / "run"
    first = train(PATTERN, SMALL_MODEL, cfg(epochs=30, patience=1), windows, out)
    assert first["early_stopped"] and first["epochs_run"] < 30
    again = train(PATTERN, SMALL_MODEL, cfg(epochs=30, patience=1, resume=True), windows, out)
    assert again["epochs_run"] == first["epochs_run"] and again["epochs_this_run"] == 0
    assert again["best_val_loss"] == first["best_val_loss"]


def test_a_network_records_the_gravity_its_windows_removed(tmp_path):
    """norm.json's input_gravity (window.gravity: remove) goes into the model config of the checkpoint,
    so that predict removes the same; a different value set by hand is refused before training."""
    from dataclasses import replace

    win = write_windows(tmp_path / "w")
    norm = json.loads((win / "norm.json").read_text())
    (win / "norm.json").write_text(json.dumps({**norm, "input_gravity": 9.81}))
    train(PATTERN, SMALL_MODEL, cfg(epochs=1), win, tmp_path / "m")
    assert load_model(tmp_path / "m" / "model.ckpt", PATTERN).cfg.input_gravity == 9.81
    with pytest.raises(ConfigError, match="model.input_gravity: is 9.8, but the windows .* remove 9.81"):
        train(PATTERN, replace(SMALL_MODEL, input_gravity=9.8), cfg(epochs=1), win, tmp_path / "m2")
    (win / "norm.json").write_text(json.dumps({**norm, "input_gravity": 1.0}))
    with pytest.raises(DataError, match="norm.json: input_gravity: expected 0 or Earth's gravity"):
        train(PATTERN, SMALL_MODEL, cfg(epochs=1), win, tmp_path / "m3")


def test_a_network_scored_on_windows_of_the_other_gravity_rule_is_refused(tmp_path):
    from libeamsnet.models.inference import check_windows_gravity

    win = write_windows(tmp_path / "w")
    net = LiBeamsNet(SMALL_MODEL, get_pattern(PATTERN))
    check_windows_gravity(net, "m.ckpt", win)  # both raw: fine
    norm = json.loads((win / "norm.json").read_text())
    (win / "norm.json").write_text(json.dumps({**norm, "input_gravity": 9.81}))
    with pytest.raises(DataError, match=r"m.ckpt: model.input_gravity: is 0.0 m/s\^2 but the windows .* remove 9.81"):
        check_windows_gravity(net, "m.ckpt", win)
