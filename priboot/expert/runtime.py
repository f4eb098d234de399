"""Where the expert's network runs.

- `onnxruntime` (default): the inference model (BatchNorm folded) exported to ONNX in memory and
  run by ONNX Runtime's CPU provider. About 2x eager torch at batch 1 on one thread, with the
  same function: outputs agree with torch to ~1e-5 m (BENCHMARKS.md, tests/test_runtime.py).
- `torch`: eager torch, the reference.

The runtime takes its thread count from `torch.get_num_threads()` when it is built, so the one
knob callers already set (`torch.set_num_threads`) governs both. `PRIBOOT_EXPERT_RUNTIME`
overrides the default, to compare runtimes on the same command.
"""

from __future__ import annotations

import io
import os
import warnings
from typing import Protocol

import numpy as np
import torch

from logs.errors import PribootError
from priboot.expert.model import ExpertNet

RUNTIMES = ("onnxruntime", "torch")
DEFAULT_RUNTIME = "onnxruntime"
RUNTIME_ENV = "PRIBOOT_EXPERT_RUNTIME"


class NetworkRuntime(Protocol):
    name: str

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, C, H, W) uint8 and (B, M) float32 -> waypoints (B, K, 2) m and target speed (B,) m/s."""
        ...


class TorchRuntime:
    name = "torch"

    def __init__(self, model: ExpertNet) -> None:
        self.model = model

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            waypoints, speed = self.model(torch.from_numpy(bev_u8), torch.from_numpy(measurement))
        return waypoints.numpy(), speed.numpy()


def onnx_bytes(model: ExpertNet) -> bytes:
    """The model as an ONNX graph with a dynamic batch dimension."""
    c = model.config
    bev = torch.zeros(1, c.channels, c.height_px, c.width_px, dtype=torch.uint8)
    example = (bev, torch.zeros(1, c.measurement_size))
    buffer = io.BytesIO()
    batch = {0: "batch"}
    with warnings.catch_warnings():  # the tracer notes that the shape checks are constant in the graph
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model, example, buffer, input_names=["bev_u8", "measurements"], output_names=["waypoints_m", "speed_mps"],
            dynamic_axes={"bev_u8": batch, "measurements": batch, "waypoints_m": batch, "speed_mps": batch},
            opset_version=17, dynamo=False,
        )  # fmt: skip
    return buffer.getvalue()


class OnnxRuntime:
    name = "onnxruntime"

    def __init__(self, model: ExpertNet, threads: int | None = None) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        # Idle pool threads would otherwise spin for the cores the simulator and clients need.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3
        self.session = ort.InferenceSession(onnx_bytes(model), options, providers=["CPUExecutionProvider"])

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        waypoints, speed = self.session.run(None, {"bev_u8": bev_u8, "measurements": measurement})
        return waypoints, speed


def default_runtime_name() -> str:
    name = os.environ.get(RUNTIME_ENV, DEFAULT_RUNTIME)
    if name not in RUNTIMES:
        raise PribootError(f"{RUNTIME_ENV}={name!r} is not a runtime; choose one of {', '.join(RUNTIMES)}")
    return name


def make_runtime(model: ExpertNet, name: str | None = None) -> NetworkRuntime:
    """The runtime `name` (None: the default) for an inference model (eval mode, see `for_inference`)."""
    name = name or default_runtime_name()
    if name == "torch":
        return TorchRuntime(model)
    if name == "onnxruntime":
        return OnnxRuntime(model)
    raise PribootError(f"unknown expert runtime {name!r}; choose one of {', '.join(RUNTIMES)}")
