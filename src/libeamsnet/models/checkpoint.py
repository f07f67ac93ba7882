"""Checkpoints of ``training.train``: read them back, rebuild the network, write them atomically.

A checkpoint is Lightning's dict; its ``hyper_parameters`` hold the pattern and the model config, which
is how ``load_model`` rebuilds the network (``weights_only`` loading: no pickle is executed).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import DataError
from ..io import torch_save
from ..patterns import PATTERN_NAMES, get_pattern
from ..physics.gravity import is_earth_gravity
from .config import ModelConfig

# model.ckpt of a train.refit_skip run: the weights the refit replaced, as fitted on the training split
# alone (validation then stays held out for the choices made on it: evaluate's val numbers, the outage
# stage's calibration and auto rule)
HELD_OUT_KEY = "libeamsnet_held_out"


def _stack_to_single(ckpt: dict, path: Path, pattern: str | None) -> dict:
    """A stack checkpoint (``lit_stack.StackModule``, e.g. last.ckpt) -> the single-network form of one of
    its patterns (the only one, or ``pattern``): hparams pattern/model, state_dict ``model.<name>``."""
    from .stack import group_patterns

    hp = ckpt["hyper_parameters"]
    names = list(hp["patterns"])
    if pattern is None and len(names) != 1:
        raise DataError(path, "patterns", f"a checkpoint of {len(names)} networks ({names}): name the pattern to load")
    pattern = pattern or names[0]
    if pattern not in names:
        raise DataError(path, "pattern", f"checkpoint is for pattern(s) {names}, expected {pattern}")
    groups = group_patterns([get_pattern(n) for n in names])
    i, k = next((i, g.index(get_pattern(pattern))) for i, g in enumerate(groups) if get_pattern(pattern) in g)
    extra = ckpt.get("libeamsnet_stack") or {}
    in_stack = extra.get("in_stack")  # train.restack: the rows each stack still holds, and who left
    state = {}
    if pattern in (extra.get("frozen") or {}):  # it left its stack: its weights when it did
        state = {"model." + n: v for n, v in extra["frozen"][pattern].items()}
    elif in_stack is not None:
        if pattern not in in_stack[i]:
            raise DataError(
                path,
                "pattern",
                f"{pattern} is not a network of this stack checkpoint ({in_stack[i]}: "
                "a batched-trial checkpoint? load a member's model.ckpt)",
            )
        k = in_stack[i].index(pattern)
    for key, t in ckpt["state_dict"].items() if not state else ():
        for prefix in (f"stacks.{i}.stacked.", f"stacks.{i}.stacked_t.", f"stacks.{i}.buf__"):
            if key.startswith(prefix):  # stacked_t: linear weights stored (K, in, out) (models.stack)
                w = t[k].T.contiguous() if prefix.endswith("stacked_t.") else t[k]
                state["model." + key[len(prefix) :].replace("__", ".")] = w
    history = (extra.get("history") or {}).get(pattern, [])
    return {
        "hyper_parameters": {"pattern": pattern, "model": hp["model"], "train": hp.get("train")},
        "state_dict": state,
        "libeamsnet_history": history,
    }


def read_checkpoint(path: str | Path, expected_pattern: str | None = None) -> dict:
    """A checkpoint written by training (one network's model.ckpt, or a stack's last.ckpt: then the
    network of ``expected_pattern``) as a single-network dict (CPU tensors); DataError if missing,
    unreadable, not ours, or of another pattern than ``expected_pattern``."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file", "does not exist (train the model first: libeamsnet train or dvc repro)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, pickle error, not a torch file ...
        raise DataError(path, "file", f"cannot be read as a checkpoint ({type(e).__name__}: {e})") from e
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if isinstance(hp, dict) and "patterns" in hp and "model" in hp and "state_dict" in ckpt:
        ckpt, hp = _stack_to_single(ckpt, path, expected_pattern), None
        hp = ckpt["hyper_parameters"]
    if not isinstance(hp, dict) or "pattern" not in hp or "model" not in hp or "state_dict" not in ckpt:
        raise DataError(path, "hyper_parameters", "not a LiBeamsNet checkpoint (no pattern/model config/state_dict)")
    if expected_pattern is not None and hp["pattern"] != expected_pattern:
        raise DataError(path, "pattern", f"checkpoint is for pattern {hp['pattern']}, expected {expected_pattern}")
    return ckpt


def load_model(ckpt_path: str | Path, expected_pattern: str | None = None, held_out: bool = False):
    """The trained ``LiBeamsNet`` of a checkpoint, in eval mode on the CPU. ``held_out``: the network as
    fitted without the validation split (before train.refit_skip; the same network without a refit).
    ``model.refitted`` says whether the two differ."""
    from .net import LiBeamsNet

    ckpt = read_checkpoint(ckpt_path, expected_pattern)
    hp = ckpt["hyper_parameters"]
    if hp["pattern"] not in PATTERN_NAMES:
        raise DataError(ckpt_path, "pattern", f"unknown pattern {hp['pattern']!r}")
    model = LiBeamsNet(ModelConfig(**hp["model"]), get_pattern(hp["pattern"]))
    refit = bool((hp.get("train") or {}).get("refit_skip"))
    if held_out and refit and not ckpt.get(HELD_OUT_KEY):
        raise DataError(
            ckpt_path,
            HELD_OUT_KEY,
            "missing: trained with train.refit_skip before the weights fitted "
            "without the validation split were kept; retrain it (dvc repro train)",
        )
    weights = {**ckpt["state_dict"], **((ckpt.get(HELD_OUT_KEY) or {}) if held_out else {})}
    state = {k.removeprefix("model."): v for k, v in weights.items() if k.startswith("model.")}
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise DataError(ckpt_path, "state_dict", f"does not match the model config: {e}") from e
    model.train_hp = dict(hp.get("train") or {})  # how it was trained (e.g. refit_skip), for its users' checks
    model.refitted = refit  # trained with train.refit_skip: load_model(held_out=True) differs
    return model.eval()


def windows_gravity(windows_dir: str | Path) -> float:
    """The g the window stage removed from the accelerometer (norm.json ``input_gravity``; 0 when the key
    is absent: windows written before window.gravity existed hold the raw specific force)."""
    path = Path(windows_dir) / "norm.json"
    if not path.is_file():
        return 0.0
    try:
        g = json.loads(path.read_text()).get("input_gravity", 0.0)
    except (ValueError, AttributeError) as e:
        raise DataError(path, "file", f"is not a JSON object: {e}") from e
    if isinstance(g, bool) or not (g == 0 or is_earth_gravity(g)):
        raise DataError(path, "input_gravity", f"expected 0 or Earth's gravity in [9.7, 9.9] m/s^2, got {g!r}")
    return float(g)


def read_norm(windows_dir: str | Path) -> dict:
    path = Path(windows_dir) / "norm.json"
    if not path.is_file():
        raise DataError(path, "file", "does not exist (needed because model.normalize is true)")
    try:
        norm = json.loads(path.read_text())
    except ValueError as e:
        raise DataError(path, "file", f"is not valid JSON: {e}") from e
    for key, n in (
        ("acc_mean", 3),
        ("acc_std", 3),
        ("gyro_mean", 3),
        ("gyro_std", 3),
        ("beams_mean", 4),
        ("beams_std", 4),
    ):
        v = norm.get(key)
        if not (
            isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)
        ):
            raise DataError(path, key, f"expected a list of {n} finite numbers, got {v!r}")
        if key.endswith("_std") and min(v) <= 0:
            raise DataError(path, key, f"standard deviations must be > 0, got {v}")
    return norm


def atomic_checkpoint_io():
    """Lightning CheckpointIO that writes to a temp file and renames: a run killed while saving
    keeps the previous last.ckpt intact instead of leaving a truncated one to resume from."""
    from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

    class AtomicCheckpointIO(TorchCheckpointIO):
        def save_checkpoint(self, checkpoint, path, storage_options=None):
            remove_stale_temps(path)
            torch_save(checkpoint, path)

    return AtomicCheckpointIO()


def remove_stale_temps(path) -> list[Path]:
    """Delete the temp files an earlier save of ``path`` left when its process was killed mid-write
    (``.<name>.*.tmp`` beside it: only one trainer writes a state folder, so none is in flight)."""
    path = Path(path)
    stale = sorted(path.parent.glob(f".{path.name}.*.tmp")) if path.parent.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return stale
