"""LiBeamsNet as an MLflow model: missing beams and the least-squares velocity from one flat row.

``LiBeamsNetServing(model, tilt_deg)`` wraps a trained ``LiBeamsNet``. Its ``forward(x)`` takes a
float tensor (B, 6 W + k), W = the window length (100), k = the number of available beams:

    x = [acc_x_0 .. acc_x_{W-1}, acc_y_0 .., acc_z_0 .., gyro_x_0 .., gyro_y_0 .., gyro_z_0 ..,
         beam_<a1>, .., beam_<ak>]            (acc m/s^2, gyro rad/s, measured available beams m/s)

and returns (B, m + 3): the m regressed missing beams (beam_<i>, ascending), then the LS velocity
vx, vy, vz [m/s] from the measured available beams completed with the regressed ones
(H = errormodel.beam_matrix(tilt_deg), v = pinv(H) y), as evaluation.model_velocity does.

``log_model(serving, run_id=...)`` logs it as one MLflow model with two flavors:

* ``pytorch``          ``mlflow.pytorch.load_model(uri)`` returns the ``LiBeamsNetServing`` module
                       (``.model`` is the LiBeamsNet, ``.pattern``, ``.tilt_deg``); pickle format, so
                       libeamsnet must be importable where it is loaded.
* ``python_function``  ``mlflow.pyfunc.load_model(uri).predict(data)`` with ``data`` a DataFrame with
                       the named columns above (any order; ``input_frame`` builds it, or
                       ``pd.DataFrame(x, columns=input_columns(pattern))`` from a (B, 6 W + k) array);
                       returns a DataFrame with the named output columns. This flavor rebuilds the
                       network from ``data/state_dict.pt`` (loaded with ``weights_only=True``) and
                       ``data/libeamsnet.json``: no pickle is read.

A network trained with ``window.gravity: remove`` (metadata ``acc_gravity_removed_mps2`` > 0) takes the
acc columns with gravity at the ping's roll and pitch already subtracted (``physics.gravity.remove_gravity``);
``libeamsnet predict`` does that from the recording's attitude channel, a direct caller must do it.

The signature names its 6 W + k ``double`` input columns and its output columns. A request that does
not fit (a missing column, a value that is not a number, unnamed rows) is answered with one line naming
what is wrong (an ``MlflowException``, INVALID_PARAMETER_VALUE: HTTP 400 from ``mlflow models serve``).
The MLmodel ``metadata`` holds the pattern, available/missing beams, tilt, window and column layout.
Models logged with an unnamed signature (602 columns by position) still load and take unnamed rows.
See docs/mlflow.md.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import DataError
from ..models.config import ModelConfig
from ..models.inference import network_gravity
from ..models.net import LiBeamsNet
from ..patterns import Pattern, get_pattern
from ..physics.beams import beam_matrix

AXES = ("x", "y", "z")
SPEC_FILE = "libeamsnet.json"
STATE_FILE = "state_dict.pt"
DATA_DIR = "data"  # the pytorch flavor's model_data folder; the pyfunc flavor reads the same folder
FORMAT_VERSION = 1


def input_columns(pattern: Pattern, window: int = 100) -> list[str]:
    """acc_x_0..acc_z_{W-1}, gyro_x_0..gyro_z_{W-1}, beam_<i> for the available beams (1-based)."""
    cols = [f"{s}_{a}_{t}" for s in ("acc", "gyro") for a in AXES for t in range(window)]
    return cols + [f"beam_{b}" for b in pattern.available]


def output_columns(pattern: Pattern) -> list[str]:
    """beam_<i> for the regressed missing beams, then vx, vy, vz."""
    return [f"beam_{b}" for b in pattern.missing] + ["vx", "vy", "vz"]


def flat_input(acc: np.ndarray, gyro: np.ndarray, beams_avail: np.ndarray) -> np.ndarray:
    """(N, 3, W) acc, (N, 3, W) gyro, (N, k) available measured beams -> (N, 6 W + k) float32."""
    acc, gyro, beams = (np.asarray(a, dtype=np.float32) for a in (acc, gyro, beams_avail))
    n = len(beams)
    if acc.ndim != 3 or acc.shape[:2] != (n, 3) or gyro.shape != acc.shape or beams.ndim != 2:
        raise DataError(
            "<input>",
            "shape",
            f"expected acc, gyro (N, 3, W) and beams (N, k), got {acc.shape}, {gyro.shape}, {beams.shape}",
        )
    return np.concatenate([acc.reshape(n, -1), gyro.reshape(n, -1), beams], axis=1)


def input_frame(acc: np.ndarray, gyro: np.ndarray, beams_avail: np.ndarray, pattern: Pattern):
    """The named-column DataFrame the pyfunc flavor takes (one row per DVL sample)."""
    import pandas as pd

    x = flat_input(acc, gyro, beams_avail)
    return pd.DataFrame(x, columns=input_columns(pattern, np.asarray(acc).shape[-1]))


class LiBeamsNetServing(nn.Module):
    """(B, 6 W + k) -> (B, m + 3): missing beams, then the LS velocity (see the module docstring)."""

    def __init__(self, model: LiBeamsNet, tilt_deg: float = 20.0):
        super().__init__()
        if not isinstance(model, LiBeamsNet):
            raise DataError("<model>", "type", f"expected a LiBeamsNet, got {type(model).__name__}")
        self.model = model
        self.tilt_deg = float(tilt_deg)
        p = model.pattern
        avail, miss = p.available_idx, p.missing_idx
        # [available..., missing...] -> beams 1..4 in order
        order = [avail.index(j) if j in avail else len(avail) + miss.index(j) for j in range(4)]
        self.register_buffer("beam_order", torch.tensor(order, dtype=torch.long))
        pinv_t = np.linalg.pinv(beam_matrix(self.tilt_deg)).T  # (4, 3): v = y @ pinv(H).T
        self.register_buffer("ls_matrix", torch.as_tensor(pinv_t, dtype=torch.float32))

    @property
    def pattern(self) -> Pattern:
        return self.model.pattern

    @property
    def window(self) -> int:
        return int(self.model.cfg.window)

    @property
    def n_inputs(self) -> int:
        return 6 * self.window + len(self.pattern.available)

    @property
    def input_columns(self) -> list[str]:
        return input_columns(self.pattern, self.window)

    @property
    def output_columns(self) -> list[str]:
        return output_columns(self.pattern)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.window, x.shape[0]
        x = x.to(self.ls_matrix.dtype)
        acc = x[:, : 3 * w].reshape(b, 3, w)
        gyro = x[:, 3 * w : 6 * w].reshape(b, 3, w)
        beams = x[:, 6 * w :]
        missing = self.model(acc, gyro, beams)
        full = torch.cat([beams, missing], dim=1).index_select(1, self.beam_order)
        return torch.cat([missing, full @ self.ls_matrix], dim=1)

    def metadata(self) -> dict[str, Any]:
        """What goes into the MLmodel ``metadata`` (and data/libeamsnet.json)."""
        from .. import __version__

        return {
            "libeamsnet_version": __version__,
            "format_version": FORMAT_VERSION,
            "pattern": self.pattern.name,
            "available_beams": list(self.pattern.available),
            "missing_beams": list(self.pattern.missing),
            "tilt_deg": self.tilt_deg,
            "window": self.window,
            "input_layout": f"acc_{{x,y,z}}_{{0..{self.window - 1}}}, gyro_{{x,y,z}}_{{0..{self.window - 1}}}, "
            + ", ".join(f"beam_{b}" for b in self.pattern.available),
            "output_columns": self.output_columns,
            "model_config": dataclasses.asdict(self.model.cfg),
            # > 0: trained with window.gravity: remove; the acc columns must then be the specific force minus
            # g (sin pitch, -sin roll cos pitch, -cos roll cos pitch) at the ping (predict does that itself)
            "acc_gravity_removed_mps2": float(self.model.cfg.input_gravity),
        }


def serving_from_model(model: LiBeamsNet, tilt_deg: float) -> LiBeamsNetServing:
    """A CPU, eval-mode copy (the caller's model is left as it is)."""
    m = copy.deepcopy(model).cpu().eval()
    return LiBeamsNetServing(m, tilt_deg).eval()


# ----------------------------------------------------------------------------------- signature
def make_signature(serving):
    """Named input and output columns. The inputs are declared optional although predict needs every one:
    MLflow checks required columns before predict runs and answers a missing one with the whole schema
    (602 columns) in its message; predict names what is missing in one line instead."""
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    return ModelSignature(
        inputs=Schema([ColSpec("double", c, required=False) for c in serving.input_columns]),
        outputs=Schema([ColSpec("double", c) for c in serving.output_columns]),
    )


def bad_request(serving: LiBeamsNetServing, problem: str):
    """One line for a request the model cannot take (HTTP 400 from ``mlflow models serve``)."""
    from mlflow.exceptions import MlflowException
    from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE

    return MlflowException(f"{serving.pattern.name}: {problem}", error_code=INVALID_PARAMETER_VALUE)


def _names(cols: list[str]) -> str:
    return ", ".join(cols) if len(cols) <= 4 else f"{', '.join(cols[:3])}, ... ({len(cols)} columns)"


def check_frame(serving: LiBeamsNetServing, data) -> np.ndarray:
    """A DataFrame with the named input columns (any order, extra ones ignored) -> (N, 6 W + k) float32;
    raises ``bad_request`` naming the first problem."""
    cols = serving.input_columns
    names = [c for c in data.columns if isinstance(c, str)]
    if not names:
        raise bad_request(
            serving,
            f"no named input column: send the {len(cols)} columns {serving.metadata()['input_layout']} by name "
            "(dataframe_split with its columns, or dataframe_records); unnamed rows are not matched to names",
        )
    missing = [c for c in cols if c not in set(names)]
    if missing:
        raise bad_request(serving, f"missing {len(missing)} of the {len(cols)} input columns: {_names(missing)}")
    data = data[cols]
    for c in cols:
        dtype = data[c].dtype
        if dtype.kind not in "fiu":
            value = data[c].iloc[0] if len(data) else None
            raise bad_request(serving, f"column {c} must hold numbers, got {dtype} (first value {value!r})")
    return data.to_numpy(dtype=np.float32)


def make_input_example(serving, n: int = 2):
    """A small, plausible named-column example: level and at rest-ish IMU, 1 m/s forward."""
    rng = np.random.default_rng(0)
    w = serving.window
    acc = rng.normal(0.0, 0.05, (n, 3, w)).astype(np.float32)
    if not network_gravity(serving.model):  # a raw specific force holds gravity; a gravity-free input does not
        acc[:, 2] += -9.81
    gyro = rng.normal(0.0, 0.001, (n, 3, w)).astype(np.float32)
    beams = (np.array([1.0, 0.0, 0.0]) @ beam_matrix(serving.tilt_deg).T)[serving.pattern.available_idx]
    return input_frame(acc, gyro, np.tile(beams, (n, 1)), serving.pattern)


def default_requirements() -> list[str]:
    import mlflow

    torch_version = torch.__version__.split("+")[0]
    return [f"mlflow=={mlflow.__version__}", f"torch=={torch_version}", "numpy", "pandas"]


# -------------------------------------------------------------------- the flavor (save / load)
def save_model(
    path,
    mlflow_model=None,
    *,
    serving: LiBeamsNetServing,
    signature=None,
    input_example=None,
    pip_requirements=None,
    metadata: dict | None = None,
    **_ignored,
) -> None:
    """Write the MLflow model folder (both flavors). Used through ``log_model`` (``Model.log``)."""
    import mlflow.pytorch
    from mlflow import pyfunc
    from mlflow.models import Model

    serving = serving.eval()
    meta = {
        **serving.metadata(),
        **((mlflow_model.metadata or {}) if mlflow_model is not None else {}),
        **(metadata or {}),
    }
    # pickle on purpose (see the module docstring); MLflow's warning about it is silenced here only
    pt_log = logging.getLogger("mlflow.pytorch")
    level = pt_log.level
    pt_log.setLevel(logging.ERROR)
    try:
        mlflow.pytorch.save_model(
            serving,
            path,
            mlflow_model=mlflow_model,
            serialization_format="pickle",
            signature=signature if signature is not None else make_signature(serving),
            input_example=input_example if input_example is not None else make_input_example(serving),
            pip_requirements=pip_requirements or default_requirements(),
            metadata=meta,
        )
    finally:
        pt_log.setLevel(level)
    path = Path(path)
    data = path / DATA_DIR
    torch.save(serving.model.state_dict(), data / STATE_FILE)
    (data / SPEC_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    model = mlflow_model if mlflow_model is not None else Model.load(path / "MLmodel")
    # Replace the pytorch flavor's pickle-based pyfunc with ours (named columns, no pickle).
    pyfunc.add_to_model(
        model, loader_module=__name__, data=DATA_DIR, conda_env="conda.yaml", python_env="python_env.yaml"
    )
    model.save(path / "MLmodel")


def read_spec(data_path: str | Path, name: str = SPEC_FILE) -> dict:
    """A model folder's JSON description (DataError naming the file when it is not one of ours)."""
    spec_path = Path(data_path) / name
    if not spec_path.is_file():
        raise DataError(spec_path, "file", "missing: not a libeamsnet MLflow model (logged by libeamsnet.mlops)")
    return json.loads(spec_path.read_text())


def build_from_dir(data_path: str | Path) -> LiBeamsNetServing:
    data_path = Path(data_path)
    spec = read_spec(data_path)
    cfg = ModelConfig(**spec["model_config"])
    model = LiBeamsNet(cfg, get_pattern(spec["pattern"]))
    state = torch.load(data_path / STATE_FILE, map_location="cpu", weights_only=True)
    model.load_state_dict(state)
    return LiBeamsNetServing(model, spec["tilt_deg"]).eval()


class LiBeamsNetPyfunc:
    """What ``mlflow.pyfunc.load_model`` wraps: ``predict(DataFrame | ndarray) -> DataFrame``."""

    def __init__(self, serving: LiBeamsNetServing):
        self.serving = serving.eval()

    def get_raw_model(self) -> LiBeamsNetServing:
        return self.serving

    def _matrix(self, data) -> np.ndarray:
        import pandas as pd

        cols = self.serving.input_columns
        named = isinstance(data, pd.DataFrame) and (data.columns.empty or isinstance(data.columns[0], str))
        if named:  # what MLflow passes under a named signature
            x = check_frame(self.serving, data)
        else:  # a model logged with the earlier unnamed signature: rows in the column order
            try:
                x = np.asarray(data, dtype=np.float32)
            except (TypeError, ValueError) as e:
                raise bad_request(self.serving, f"the input rows must hold numbers ({e})") from None
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != len(cols):
            raise bad_request(self.serving, f"expected (N, {len(cols)}) input values, got shape {x.shape}")
        if not (x.flags.writeable and x.flags.c_contiguous):
            x = np.array(x, dtype=np.float32, order="C")
        return x

    def predict(self, data, params: dict | None = None):
        import pandas as pd

        x = self._matrix(data)
        with torch.inference_mode():
            y = self.serving(torch.from_numpy(x)).double().numpy()
        index = data.index if isinstance(data, pd.DataFrame) else None
        return pd.DataFrame(y, columns=self.serving.output_columns, index=index)


def _load_pyfunc(data_path, model_config=None) -> LiBeamsNetPyfunc:
    """The pyfunc loader (``loader_module: libeamsnet.serving`` in the MLmodel)."""
    return LiBeamsNetPyfunc(build_from_dir(data_path))


def load_serving(model_uri: str) -> LiBeamsNetServing:
    """The wrapper rebuilt from the weights (no pickle): ``.model`` is the LiBeamsNet."""
    import mlflow.artifacts

    local = mlflow.artifacts.download_artifacts(artifact_uri=model_uri)
    return build_from_dir(Path(local) / DATA_DIR)


def log_model(
    serving: LiBeamsNetServing,
    *,
    run_id: str,
    name: str = "model",
    metadata: dict | None = None,
    tags: dict | None = None,
    pip_requirements: list[str] | None = None,
):
    """Log ``serving`` into run ``run_id`` (the global tracking URI must be the run's). -> ModelInfo."""
    from mlflow.models import Model

    return Model.log(
        artifact_path=None,
        name=name,
        flavor=sys.modules[__name__],
        run_id=run_id,
        metadata=metadata,
        tags=tags,
        serving=serving.eval(),
        pip_requirements=pip_requirements,
    )
