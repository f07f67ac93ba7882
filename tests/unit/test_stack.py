"""Several patterns' networks trained as one stack equal each network trained alone; recipes; health."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import yaml

from helpers.data import write_windows
from libeamsnet.errors import ConfigError
from libeamsnet.models import stack_forward
from libeamsnet.models.checkpoint import load_model
from libeamsnet.models.components.dropout import use_fast_dropout
from libeamsnet.models.components.numerics import flush_subnormal_state
from libeamsnet.models.config import ModelConfig, TrainConfig, load_model_config, load_recipe, load_train_config
from libeamsnet.models.health import dead_fractions, last_layer_dead
from libeamsnet.models.net import LiBeamsNet
from libeamsnet.models.schedule import lr_factor
from libeamsnet.models.stack import StackedNets, clip_per_network, group_patterns, move_optimizer_state
from libeamsnet.models.training import TrainOutputs, train, train_patterns
from libeamsnet.patterns import get_pattern

PATTERNS = ["missing-2-4", "missing-1-3", "missing-1-2-3"]  # two pairs (one stack) + a three-missing (another)
SMALL = ModelConfig(hidden=[32, 16], conv_filters=2)
TINY_DEFAULT = dataclasses.replace(SMALL, normalize=True, init="torch", stats=True, skip=True, dropout=0.1)


def fast(**kw) -> TrainConfig:
    return TrainConfig(**{"epochs": 3, "progress_bar": False, "compile_optimizer": False, "lr": 1e-3, **kw})


@pytest.fixture(scope="module")
def windows(tmp_path_factory):
    return write_windows(tmp_path_factory.mktemp("w"))


def val_predictions(model_ckpt, pattern: str, windows) -> np.ndarray:
    z = np.load(windows / "val.npz")
    p = get_pattern(pattern)
    with torch.no_grad():
        return load_model(model_ckpt, pattern)(
            torch.from_numpy(z["acc"]),
            torch.from_numpy(z["gyro"]),
            torch.from_numpy(z["beams_meas"][:, p.available_idx]),
        ).numpy()


@pytest.mark.parametrize(
    "model_cfg, train_cfg",
    [
        (SMALL, fast()),  # the paper's recipe, narrow
        (
            TINY_DEFAULT,
            fast(
                optimizer="adamw",
                weight_decay=1e-4,
                scheduler="cosine",
                warmup_epochs=1.0,
                grad_clip=0.5,
                batch_size=64,
            ),
        ),  # the default recipe's mechanics
    ],
    ids=["paper", "default"],
)
def test_a_network_trained_in_the_stack_equals_it_trained_alone(windows, tmp_path, model_cfg, train_cfg):
    together = train_patterns(
        PATTERNS, model_cfg, train_cfg, windows, TrainOutputs.in_root(tmp_path / "stack", PATTERNS)
    )
    for p in PATTERNS:
        alone = train(p, model_cfg, train_cfg, windows, tmp_path / f"alone-{p}")
        assert together[p]["best_epoch"] == alone["best_epoch"]
        assert together[p]["best_val_loss"] == pytest.approx(alone["best_val_loss"], rel=1e-4)
        np.testing.assert_allclose(
            val_predictions(tmp_path / "stack" / p / "model.ckpt", p, windows),
            val_predictions(tmp_path / f"alone-{p}" / "model.ckpt", p, windows),
            rtol=1e-4,
            atol=1e-5,
        )


def test_networks_of_other_shapes_go_to_other_stacks_and_keep_their_order():
    groups = group_patterns([get_pattern(p) for p in ["missing-1-2-3", "missing-2-4", "missing-1-3", "missing-2-3-4"]])
    assert [[p.name for p in g] for g in groups] == [["missing-1-2-3", "missing-2-3-4"], ["missing-2-4", "missing-1-3"]]


STACK_CFGS = {
    "paper": dataclasses.replace(SMALL, dropout=0.2),
    "default": TINY_DEFAULT,
    "layernorm": dataclasses.replace(TINY_DEFAULT, norm="layer"),
    "pool-fuse-clip": dataclasses.replace(TINY_DEFAULT, pool=4, fuse_beams=True, stats_clip=0.1, activation="gelu"),
    "stats-log": dataclasses.replace(TINY_DEFAULT, stats_log=True),
}


def stacked_pair(cfg, fast_dropout=True, norm=(None, None)):
    """Two pair networks (other seeds, other patterns) and their stack; LayerNorm made non-trivial."""
    nets, fit = [], torch.Generator().manual_seed(9)
    fit_acc, fit_gyro = torch.randn(50, 3, 100, generator=fit), torch.randn(50, 3, 100, generator=fit)
    for seed, (p, nm) in enumerate(zip(["missing-2-4", "missing-1-3"], norm)):
        torch.manual_seed(seed)
        net = LiBeamsNet(cfg, get_pattern(p))
        if nm is not None:
            net.set_normalization(nm)
        if cfg.scales_stats():
            net.set_stats_scaling(fit_acc, fit_gyro)  # the same training windows: shared scaling
        if fast_dropout:
            use_fast_dropout(net)
        with torch.no_grad():  # LayerNorm starts as the identity affine map: make it count
            for m in net.modules():
                if isinstance(m, torch.nn.LayerNorm):
                    m.weight.uniform_(0.5, 1.5), m.bias.uniform_(-0.5, 0.5)
        nets.append(net)
    return nets, StackedNets(nets)


def stacked_grad(stack, name, k):
    t = stack.stacked_t if name in stack.transposed else stack.stacked
    g = t[name.replace(".", "__")].grad[k]
    return g.transpose(0, 1) if name in stack.transposed else g


@pytest.mark.parametrize("cfg", STACK_CFGS.values(), ids=STACK_CFGS.keys())
@pytest.mark.parametrize("fast_dropout", [True, False], ids=["fast-dropout", "nn-dropout"])
def test_stacked_forward_and_gradients_are_each_networks(cfg, fast_dropout):
    nets, stack = stacked_pair(cfg, fast_dropout)
    assert stack_forward.applies(stack.base, stack.buffer_views())  # the batched path, not vmap
    acc, gyro, beams = torch.randn(7, 3, 100), torch.randn(7, 3, 100), torch.randn(2, 7, 2)
    stack.set_train_mode(False)
    out = stack(acc, gyro, beams)
    for k, net in enumerate(nets):
        torch.testing.assert_close(out[k], net.eval()(acc, gyro, beams[k]), rtol=1e-5, atol=1e-6)
        assert set(stack.state_of(k)) == set(net.state_dict())
    stack.set_train_mode(True)  # dropout: the stack draws the mask each solo network draws
    torch.manual_seed(5)
    stack(acc, gyro, beams).square().sum().backward()
    for k, net in enumerate(nets):
        torch.manual_seed(5)
        net.train()(acc, gyro, beams[k]).square().sum().backward()
        for name, p in net.named_parameters():
            torch.testing.assert_close(stacked_grad(stack, name, k), p.grad, rtol=1e-4, atol=1e-5)
    if cfg.dropout:  # and the mask did drop something: eval and train outputs differ
        assert not torch.allclose(stack(acc, gyro, beams), out)


def test_networks_with_their_own_imu_standardisation_take_the_vmap_path():
    cfg = dataclasses.replace(TINY_DEFAULT, normalize=True)
    norm = {
        "acc_mean": [0.1, 0.2, 9.8],
        "acc_std": [0.5, 0.4, 0.3],
        "gyro_mean": [0.0, 0.01, 0.0],
        "gyro_std": [0.02, 0.03, 0.04],
        "beams_mean": [1.0, -1.0, 1.0, -1.0],
        "beams_std": [0.5, 0.5, 0.6, 0.6],
    }
    other = {**norm, "acc_std": [1.0, 1.0, 1.0]}
    nets, stack = stacked_pair(cfg, norm=(norm, other))
    assert not stack_forward.applies(stack.base, stack.buffer_views())
    _, shared = stacked_pair(cfg, norm=(norm, norm))
    assert stack_forward.applies(shared.base, shared.buffer_views())
    stack.set_train_mode(False)
    acc, gyro, beams = torch.randn(5, 3, 100), torch.randn(5, 3, 100), torch.randn(2, 5, 2)
    out = stack(acc, gyro, beams)
    for k, net in enumerate(nets):
        torch.testing.assert_close(out[k], net.eval()(acc, gyro, beams[k]), rtol=1e-5, atol=1e-6)


def test_gradient_clipping_is_per_network():
    torch.manual_seed(0)
    grads = [torch.randn(3, 5, 4), torch.randn(3, 4)]
    params = [torch.nn.Parameter(torch.zeros_like(g)) for g in grads]
    for p, g in zip(params, grads):
        p.grad = g.clone()
    norms = clip_per_network(params, max_norm=1.0)
    for k in range(3):
        solo = [torch.nn.Parameter(torch.zeros_like(g[k])) for g in grads]
        for p, g in zip(solo, grads):
            p.grad = g[k].clone()
        want = torch.nn.utils.clip_grad_norm_(solo, 1.0)
        assert float(norms[k]) == pytest.approx(float(want), rel=1e-6)
        for p, s in zip(params, solo):
            torch.testing.assert_close(p.grad[k], s.grad, rtol=1e-5, atol=1e-7)


def test_early_stopping_ends_one_network_and_keeps_its_best_weights(windows, tmp_path):
    res = train_patterns(
        PATTERNS[:2],
        SMALL,
        fast(epochs=6, lr=0.05, optimizer="sgd", patience=1),
        windows,
        TrainOutputs.in_root(tmp_path, PATTERNS[:2]),
    )
    for p in PATTERNS[:2]:
        m = res[p]
        assert m["best_epoch"] <= m["epochs_run"] <= 6
        if m["early_stopped"]:
            assert m["epochs_run"] == m["best_epoch"] + 1  # patience 1: one epoch without improvement


def test_dead_units_of_a_constructed_network():
    net = LiBeamsNet(ModelConfig(hidden=[8, 4], conv_filters=2), get_pattern("missing-2-4")).eval()
    with torch.no_grad():
        first, last = net.fc[2], net.fc[4]  # Flatten, Dropout, Linear, ReLU, Linear, ReLU
        first.bias[:3] = -1e6  # three of eight units can never fire
        last.weight.zero_()
        last.bias.fill_(-1.0)  # the whole last hidden layer is dead
    acc, gyro, beams4 = torch.randn(64, 3, 100), torch.randn(64, 3, 100), torch.randn(64, 4)
    fractions = dead_fractions(net, acc, gyro, beams4, get_pattern("missing-2-4"))
    assert fractions[1] == 1.0 and last_layer_dead(fractions)
    assert 3 / 8 <= fractions[0] < 1.0  # at least the three forced units
    assert not last_layer_dead([0.0, 0.5])


def test_layernorm_sits_before_each_hidden_activation_and_is_off_in_the_paper_network():
    pattern = get_pattern("missing-1-2")
    kinds = [type(m).__name__ for m in LiBeamsNet(dataclasses.replace(SMALL, norm="layer"), pattern).fc]
    assert kinds == ["Flatten", "Dropout", "Linear", "LayerNorm", "ReLU", "Linear", "LayerNorm", "ReLU"]
    assert not any(isinstance(m, torch.nn.LayerNorm) for m in LiBeamsNet(ModelConfig(), pattern).modules())
    with pytest.raises(ConfigError, match="norm"):
        ModelConfig(norm="batch").check()


def test_recipe_presets_and_explicit_values(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"train": {"recipe": "paper"}}))
    paper_t, paper_m = load_train_config(params), load_model_config(params)
    assert (paper_t.optimizer, paper_t.lr, paper_t.batch_size, paper_t.epochs) == ("rmsprop", 0.01, 32, 50)
    assert paper_m == ModelConfig()  # the paper's network exactly (dataclass defaults)
    params.write_text(yaml.safe_dump({"train": {"recipe": "default", "lr": 0.0123}, "model": {"dropout": 0.3}}))
    t, m = load_train_config(params), load_model_config(params)
    assert t.lr == 0.0123 and m.dropout == 0.3  # params.yaml wins over the recipe
    recipe = load_recipe("default")
    for key, value in recipe["train"].items():
        if key != "lr":
            assert getattr(t, key) == value, key
    assert all(getattr(m, k) == v for k, v in recipe["model"].items() if k != "dropout") and m.window == 100
    params.write_text(yaml.safe_dump({"train": {"recipe": "fancy"}}))
    with pytest.raises(ConfigError, match=r"\[train\]: recipe: must be one of \['default', 'paper'\]"):
        load_train_config(params)


def test_cosine_schedule_with_warm_up():
    assert lr_factor("none", 5, 10) == 1.0
    assert lr_factor("cosine", 0, 100) == pytest.approx(1.0)
    assert lr_factor("cosine", 50, 100) == pytest.approx(0.5)
    assert lr_factor("cosine", 100, 100) == pytest.approx(0.0, abs=1e-12)
    assert lr_factor("cosine", 4, 100, warmup=0.1) == pytest.approx(0.5)  # (4 + 1) / 10
    assert lr_factor("onecycle", 30, 100) == pytest.approx(1.0)


def test_a_resume_with_other_training_settings_is_refused(windows, tmp_path):
    out = tmp_path / "run"
    train(PATTERNS[0], SMALL, fast(epochs=1), windows, out)
    with pytest.raises(ConfigError, match=r"train.lr: 0.001 in the checkpoint, 0.005 now.*train.resume=false"):
        train(PATTERNS[0], SMALL, fast(epochs=2, lr=5e-3, resume=True), windows, out)
    with pytest.raises(ConfigError, match="train.optimizer: 'rmsprop' in the checkpoint, 'adam' now"):
        train(PATTERNS[0], SMALL, fast(epochs=2, optimizer="adam", resume=True), windows, out)
    more = train(PATTERNS[0], SMALL, fast(epochs=2, resume=True), windows, out)  # more epochs: allowed
    assert more["resumed_from_epoch"] == 1 and more["epochs_run"] == 2


def test_trainer_test_and_predict_work_on_the_stack(windows, tmp_path):
    """Lightning's own test/predict loops run on the module (public hooks only), in eval mode."""
    import lightning.pytorch as pl

    from libeamsnet.data.datamodule import WindowDataModule
    from libeamsnet.models.lit_stack import StackModule

    cfg = dataclasses.replace(TINY_DEFAULT, dropout=0.5)  # eval mode must switch dropout off
    from libeamsnet.models.checkpoint import read_norm

    module = StackModule(PATTERNS, dataclasses.asdict(cfg), dataclasses.asdict(fast()), norm=read_norm(windows))
    dm = WindowDataModule(windows, None, 32, window=100, val_batch_size=1000)
    trainer = pl.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False)
    (scores,) = trainer.test(module, dm, verbose=False)
    z = np.load(windows / "test.npz")
    for p in PATTERNS:
        pat = get_pattern(p)
        net = module.net(p)
        with torch.no_grad():
            want = net(
                torch.from_numpy(z["acc"]),
                torch.from_numpy(z["gyro"]),
                torch.from_numpy(z["beams_meas"][:, pat.available_idx]),
            ).numpy()
        mse = float(np.mean((want - z["beams_meas"][:, pat.missing_idx]) ** 2))
        assert scores[f"test_loss/{p}"] == pytest.approx(mse, rel=1e-5)
        (batch,) = trainer.predict(module, dm)
        assert np.allclose(batch[p].numpy(), want, atol=1e-6)  # twice the same: no dropout in predict


@pytest.mark.parametrize("compiled", [True, False])
def test_the_optimizer_compile_is_announced_only_when_it_happens(windows, tmp_path, capsys, compiled):
    """The first step's torch.compile takes 10-20 s on a fresh machine: a log says why the first epoch waits."""
    train("missing-2-4", SMALL, fast(epochs=1, compile_optimizer=compiled, optimizer="rmsprop"), windows, tmp_path)
    said = "compiles the fused RMSprop kernel" in capsys.readouterr().out
    assert said == compiled


@pytest.mark.parametrize("optimizer", ["adamw", "adam"])
def test_networks_with_their_own_learning_rates_equal_them_trained_alone(windows, tmp_path, optimizer):
    """Batched Optuna trials: several networks of one pattern, each with its learning rate and weight
    decay, in one stack equal each trained alone with those values (default recipe mechanics)."""
    cfg = fast(optimizer=optimizer, scheduler="cosine", warmup_epochs=1.0, grad_clip=0.5, batch_size=64)
    members = [
        {"key": "t0", "pattern": "missing-2-4", "lr": 1e-3, "weight_decay": 1e-4},
        {"key": "t1", "pattern": "missing-2-4", "lr": 3e-3, "weight_decay": 1e-2},
        {"key": "t2", "pattern": "missing-1-2-3", "lr": 2e-3, "weight_decay": 0.0},
    ]
    out = TrainOutputs({m["key"]: tmp_path / "batch" / m["key"] for m in members}, tmp_path / "batch")
    together = train_patterns([], TINY_DEFAULT, cfg, windows, out, members=members)
    for m in members:
        solo_cfg = dataclasses.replace(cfg, lr=m["lr"], weight_decay=m["weight_decay"])
        alone = train(m["pattern"], TINY_DEFAULT, solo_cfg, windows, tmp_path / f"alone-{m['key']}")
        assert together[m["key"]]["pattern"] == m["pattern"]
        assert together[m["key"]]["best_epoch"] == alone["best_epoch"]
        assert together[m["key"]]["best_val_loss"] == pytest.approx(alone["best_val_loss"], rel=1e-4)
        np.testing.assert_allclose(
            val_predictions(tmp_path / "batch" / m["key"] / "model.ckpt", m["pattern"], windows),
            val_predictions(tmp_path / f"alone-{m['key']}" / "model.ckpt", m["pattern"], windows),
            rtol=1e-4,
            atol=1e-5,
        )
    ckpt = torch.load(tmp_path / "batch" / "t1" / "model.ckpt", weights_only=False)
    assert ckpt["hyper_parameters"]["train"]["lr"] == 3e-3 and ckpt["hyper_parameters"]["pattern"] == "missing-2-4"
    from libeamsnet.errors import DataError
    from libeamsnet.models.checkpoint import read_checkpoint

    with pytest.raises(DataError, match="not a network of this stack checkpoint"):  # two trials of one pattern
        read_checkpoint(tmp_path / "batch" / "last.ckpt", "missing-2-4")
    with pytest.raises(ConfigError, match="adam or adamw"):
        train_patterns(
            [],
            TINY_DEFAULT,
            dataclasses.replace(cfg, optimizer="rmsprop"),
            windows,
            TrainOutputs({m["key"]: tmp_path / "r" / m["key"] for m in members}, tmp_path / "r"),
            members=members,
        )


def test_a_stack_keeps_selected_networks_with_their_optimizer_rows():
    """StackedNets.select + move_optimizer_state: the kept networks compute and step as before."""
    nets = []
    for seed in range(3):
        torch.manual_seed(seed)
        nets.append(LiBeamsNet(TINY_DEFAULT, get_pattern("missing-2-4")).eval())
    full, part = StackedNets(nets), StackedNets(nets)
    acc, gyro, beams = torch.randn(5, 3, 100), torch.randn(5, 3, 100), torch.randn(3, 5, 2)
    opts = [torch.optim.AdamW(s.parameters(), lr=1e-2) for s in (full, part)]
    for stack, opt in zip((full, part), opts):  # one step each: the optimizers have state
        stack.set_train_mode(False)
        stack(acc, gyro, beams).square().sum().backward()
        opt.step()
    move_optimizer_state(opts[1], part.select([0, 2]), [0, 2])
    assert part.k == 2 and len(opts[1].state) == len(list(part.parameters()))
    for stack, opt, b in ((full, opts[0], beams), (part, opts[1], beams[[0, 2]])):
        opt.zero_grad()
        stack(acc, gyro, b).square().sum().backward()
        opt.step()
    for k_part, k_full in ((0, 0), (1, 2)):
        a, b = part.state_of(k_part), full.state_of(k_full)
        assert all(torch.allclose(a[n], b[n], rtol=1e-5, atol=1e-7) for n in a)
    torch.testing.assert_close(part(acc, gyro, beams[[0, 2]]), full(acc, gyro, beams)[[0, 2]], rtol=1e-5, atol=1e-6)


RESTACK = ["missing-2-4", "missing-1-3", "missing-1-2", "missing-1-2-3", "missing-2-3-4"]


def stopping(**kw) -> TrainConfig:  # networks that stop at different epochs (seen on these windows)
    return fast(
        **{"epochs": 10, "optimizer": "adamw", "lr": 0.02, "patience": 1, "batch_size": 64, "grad_clip": 0.5, **kw}
    )


@pytest.mark.parametrize("lr", [0.01, 0.02], ids=["two-stay", "a-stack-empties"])
def test_networks_that_stopped_leave_the_stack_and_nothing_else_changes(windows, tmp_path, lr):
    """lr 0.01: one pair network leaves, two stay (their rows must keep their optimizer state); lr 0.02:
    the three-missing stack empties while a pair network trains on."""
    cfg = dataclasses.replace(TINY_DEFAULT, dropout=0.0)
    runs = {
        r: train_patterns(
            RESTACK, cfg, stopping(restack=r, lr=lr), windows, TrainOutputs.in_root(tmp_path / str(r), RESTACK)
        )
        for r in (True, False)
    }
    ran = sorted({m["epochs_run"] for m in runs[True].values()})
    assert len(ran) >= 3 and ran[0] < ran[-1]  # networks left at different epochs, in both stacks' groups
    for p in RESTACK:
        a, b = runs[True][p], runs[False][p]
        assert (a["best_epoch"], a["epochs_run"], a["early_stopped"]) == (
            b["best_epoch"],
            b["epochs_run"],
            b["early_stopped"],
        )
        assert a["best_val_loss"] == pytest.approx(b["best_val_loss"], rel=1e-4)
        np.testing.assert_allclose(
            val_predictions(tmp_path / "True" / p / "model.ckpt", p, windows),
            val_predictions(tmp_path / "False" / p / "model.ckpt", p, windows),
            rtol=1e-4,
            atol=1e-5,
        )
        hist = torch.load(tmp_path / "True" / p / "model.ckpt", weights_only=False)["libeamsnet_history"]
        assert [h["epoch"] for h in hist] == list(range(1, a["epochs_run"] + 1))  # none after it left


def test_a_run_resumed_after_networks_left_the_stack_equals_the_uninterrupted_run(windows, tmp_path):
    cfg = dataclasses.replace(TINY_DEFAULT, dropout=0.0)
    straight = train_patterns(RESTACK, cfg, stopping(), windows, TrainOutputs.in_root(tmp_path / "s", RESTACK))
    cut = sorted({m["epochs_run"] for m in straight.values()})[1]  # after the first networks left
    out = TrainOutputs.in_root(tmp_path / "r", RESTACK)
    first = train_patterns(RESTACK, cfg, stopping(epochs=cut), windows, out)
    assert any(m["early_stopped"] for m in first.values()) and not all(m["early_stopped"] for m in first.values())
    resumed = train_patterns(RESTACK, cfg, stopping(resume=True), windows, out)
    for p in RESTACK:
        assert (
            resumed[p]["epochs_run"] == straight[p]["epochs_run"]
            and resumed[p]["best_epoch"] == straight[p]["best_epoch"]
        )
        np.testing.assert_allclose(
            val_predictions(tmp_path / "r" / p / "model.ckpt", p, windows),
            val_predictions(tmp_path / "s" / p / "model.ckpt", p, windows),
            rtol=1e-4,
            atol=1e-5,
        )


def test_one_network_out_of_a_restacked_last_checkpoint(windows, tmp_path):
    """read_checkpoint(last.ckpt, pattern) after networks left their stack: a network still in it gets
    its row (the stack's rows moved), one that left gets its weights of the epoch it left (whose
    validation loss its history records)."""
    from libeamsnet.models.checkpoint import read_checkpoint

    cfg = dataclasses.replace(TINY_DEFAULT, dropout=0.0)
    res = train_patterns(RESTACK, cfg, stopping(lr=0.01), windows, TrainOutputs.in_root(tmp_path, RESTACK))
    z = np.load(windows / "val.npz")
    left = [p for p in RESTACK if res[p]["epochs_run"] < max(m["epochs_run"] for m in res.values())]
    assert left and len(left) < len(RESTACK)
    for p in RESTACK:
        ckpt = read_checkpoint(tmp_path / "stack" / "last.ckpt", p)
        net = LiBeamsNet(cfg, get_pattern(p))
        net.load_state_dict({k.removeprefix("model."): v for k, v in ckpt["state_dict"].items()})
        pat = get_pattern(p)
        with torch.no_grad():
            pred = net.eval()(
                torch.from_numpy(z["acc"]),
                torch.from_numpy(z["gyro"]),
                torch.from_numpy(z["beams_meas"][:, pat.available_idx]),
            ).numpy()
        mse = float(np.mean((pred - z["beams_meas"][:, pat.missing_idx]).astype(np.float64) ** 2))
        assert mse == pytest.approx(ckpt["libeamsnet_history"][-1]["val_loss"], rel=1e-5), p


class _Subnormal(__import__("lightning").pytorch.Callback):
    """Records what 1e-30 * 1e-10 (a subnormal float32) evaluates to while the network trains."""

    def on_train_batch_start(self, trainer, module, batch, batch_idx):
        self.value = float(torch.tensor([1e-30]) * 1e-10)


def test_flush_to_zero_holds_during_fit_only_and_changes_no_weight(windows, tmp_path):
    runs = {}
    for flush in (True, False):
        probe = _Subnormal()
        cfg = fast(epochs=2, flush_denormal=flush, optimizer="adamw")
        out = tmp_path / str(flush)
        runs[flush] = train_patterns(
            PATTERNS[:1], SMALL, cfg, windows, TrainOutputs.in_root(out, PATTERNS[:1]), callbacks=[probe]
        )[PATTERNS[0]]
        assert (probe.value == 0.0) is flush  # flushed while training when asked
        assert float(torch.tensor([1e-30]) * 1e-10) > 0  # and the process default is back afterwards
    assert runs[True]["best_val_loss"] == runs[False]["best_val_loss"]
    np.testing.assert_array_equal(
        val_predictions(tmp_path / "True" / PATTERNS[0] / "model.ckpt", PATTERNS[0], windows),
        val_predictions(tmp_path / "False" / PATTERNS[0] / "model.ckpt", PATTERNS[0], windows),
    )


def test_subnormal_optimizer_moments_are_flushed_and_normal_ones_kept():
    p = torch.nn.Parameter(torch.zeros(4))
    opt = torch.optim.AdamW([p], lr=1e-3)
    p.grad = torch.ones(4)
    opt.step()
    st = opt.state[p]
    st["exp_avg"].copy_(torch.tensor([1e-39, -1e-40, 1e-37, -0.5]))  # two subnormal, two normal
    st["exp_avg_sq"].copy_(torch.tensor([1e-45, 1e-6, 0.0, 2.0]))
    flush_subnormal_state(opt)
    assert st["exp_avg"].tolist() == pytest.approx([0.0, 0.0, 1e-37, -0.5], rel=1e-6)
    assert st["exp_avg_sq"].tolist() == pytest.approx([0.0, 1e-6, 0.0, 2.0], rel=1e-6)
    assert st["exp_avg"][2] != 0  # the smallest normal numbers stay
