"""Windowed data (data/windows/{train,val,test}.npz) as in-memory tensors for Lightning.

The whole data set is a few tens of MB, so each split is loaded once, checked, and kept as tensors.
Batches are gathered straight from those tensors: a batch sampler yields one index tensor per
Lightning batch (a fresh permutation each epoch, seeded by ``seed`` and the epoch number so that a
resumed run shuffles exactly as an uninterrupted one) and the DataLoader runs with
``batch_size=None``, so there is no per-sample ``__getitem__`` and no collation -- one
``index_select`` per array.

``steps_per_batch`` > 1 makes each training "batch" a chunk of that many consecutive minibatches of
the same permutation (the LightningModule takes one optimizer step per minibatch): the sequence of
minibatches is identical for every value, only Lightning's fixed per-batch cost (~0.4 ms, as much
as 10 % of a step here) is paid once per chunk.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset, Sampler

from ..patterns import Pattern
from .windows import TARGETS, load_windows


def load_window_tensors(path: str | Path, window: int) -> dict[str, torch.Tensor]:
    """One split's float arrays (``windows.load_windows``, checked) as float32 tensors."""
    arrays = load_windows(path, window, ("acc", "gyro", "v", "beams_ref", "beams_meas"))
    return {k: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)) for k, a in arrays.items()}


class EpochBatchSampler(Sampler):
    """Yields index tensors of ``batch_size`` rows: a new permutation every epoch (or in order).

    Lightning calls ``set_epoch`` before each epoch; the permutation depends only on (seed, epoch),
    which makes shuffling reproducible and identical after a resume.
    """

    def __init__(self, n: int, batch_size: int, shuffle: bool, seed: int = 0):
        self.n, self.batch_size, self.shuffle, self.seed = n, batch_size, shuffle, seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return -(-self.n // self.batch_size)

    def __iter__(self):
        # A generator: the permutation is drawn at the first next(), not when the iterator is made.
        # Lightning creates the epoch's iterator before set_epoch() when it resumes a run.
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
            order = torch.randperm(self.n, generator=g)
        else:
            order = torch.arange(self.n)
        for i in range(len(self)):
            yield order[i * self.batch_size : (i + 1) * self.batch_size]


class TensorBatches(Dataset):
    """``ds[index_tensor]`` -> the tuple of rows of every tensor (one ``index_select`` each)."""

    def __init__(self, *tensors: torch.Tensor):
        self.tensors = tensors

    def __len__(self) -> int:
        return self.tensors[0].shape[0]

    def __getitem__(self, idx: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(t.index_select(0, idx) for t in self.tensors)


def _identity(batch):
    return batch


class WindowDataModule(LightningDataModule):
    """Inputs (acc, gyro, available measured beams) and target (missing beams) of one pattern; with
    ``pattern=None`` all four measured beams and all four targets (the stacked trainer picks each
    network's columns itself).

    ``target``: "measured" -> the missing beams of ``beams_meas`` (what the DVL would have reported),
    "reference" -> of the error-free ``beams_ref``. The available beams fed to the network are always
    the measured ones.
    """

    def __init__(
        self,
        windows_dir: str | Path,
        pattern: Pattern | None,
        batch_size: int,
        target: str = "measured",
        seed: int = 0,
        *,
        window: int = 100,
        val_batch_size: int = 1024,
        steps_per_batch: int = 1,
    ):
        super().__init__()
        if target not in TARGETS:
            raise ValueError(f"target must be one of {sorted(TARGETS)}, got {target!r}")
        self.windows_dir, self.pattern = Path(windows_dir), pattern
        self.batch_size, self.target, self.seed, self.window = batch_size, target, seed, window
        self.val_batch_size, self.steps_per_batch = val_batch_size, steps_per_batch
        self.splits: dict[str, TensorBatches] = {}

    def split(self, name: str) -> TensorBatches:
        """Load (once) and return one split as (acc, gyro, beams_available, beams_missing)."""
        if name not in self.splits:
            arrays = load_window_tensors(self.windows_dir / f"{name}.npz", self.window)
            beams_in, target = arrays["beams_meas"], arrays[TARGETS[self.target]]
            if self.pattern is not None:  # column selection once here, contiguous, not on every batch
                beams_in = beams_in[:, self.pattern.available_idx].contiguous()
                target = target[:, self.pattern.missing_idx].contiguous()
            self.splits[name] = TensorBatches(arrays["acc"], arrays["gyro"], beams_in, target)
        return self.splits[name]

    def setup(self, stage: str | None = None) -> None:
        if stage in (None, "fit"):
            self.split("train"), self.split("val")
        if stage in (None, "test", "predict"):
            self.split("test")

    @property
    def n_train(self) -> int:
        return len(self.split("train"))

    @property
    def n_val(self) -> int:
        return len(self.split("val"))

    def _loader(self, name: str, batch_size: int, shuffle: bool) -> DataLoader:
        ds = self.split(name)
        sampler = EpochBatchSampler(len(ds), batch_size, shuffle, self.seed)
        # batch_size=None: the sampler's index tensor *is* the batch; _identity skips default_convert.
        # Own generator: creating an iterator draws a worker base seed, which must not come from the
        # global RNG that dropout uses (it would make a resumed run differ from an uninterrupted one).
        return DataLoader(
            ds,
            sampler=sampler,
            batch_size=None,
            collate_fn=_identity,
            num_workers=0,
            generator=torch.Generator().manual_seed(self.seed),
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.batch_size * self.steps_per_batch, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", self.val_batch_size, shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", self.val_batch_size, shuffle=False)

    def predict_dataloader(self) -> DataLoader:  # the test split, in order
        return self._loader("test", self.val_batch_size, shuffle=False)
