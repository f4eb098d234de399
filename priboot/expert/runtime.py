"""Where the expert's network runs.

- `onnxruntime` (default): the inference model (BatchNorm folded) exported to ONNX in memory and
  run by ONNX Runtime's CPU provider. About 2x eager torch at batch 1 on one thread, with the
  same function: outputs agree with torch to ~1e-5 m (BENCHMARKS.md, tests/test_runtime.py).
- `openvino-int8`: the convolutions quantized to int8 (per-channel weights, activations
  calibrated by ONNX Runtime's post-training quantizer on recorded observations; the dense
  layers stay float) and run by OpenVINO, which pays at batch sizes a server reaches (about 4x
  ONNX Runtime's float at batch 32 on an AMX/VNNI CPU). Outputs differ from float by up to
  0.23 m at the farthest waypoint on an AMX/VNNI CPU and 0.85 m on one with AVX2 only (int16
  pair sums), at most 6 % of the distance ahead (README). Needs the `openvino` extra.
- `torch`: eager torch, the reference.

The runtime takes its thread count from `torch.get_num_threads()` when it is built, so the one
knob callers already set (`torch.set_num_threads`) governs both. `PRIBOOT_EXPERT_RUNTIME`
overrides the default, to compare runtimes on the same command.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import logging
import os
import sys
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.npz import NPZ_ERRORS, read_npz
from logs.outputs import OutputKind
from priboot.expert import DEFAULT_RUNTIME, RUNTIMES
from priboot.expert.device import DEFAULT_DEVICE, torch_device
from priboot.expert.features import LAYOUT
from priboot.expert.model import ExpertNet, ModelConfig, check_inputs
from priboot.paths import cache_dir

RUNTIME_ENV = "PRIBOOT_EXPERT_RUNTIME"
EXPORT_VERSION = 2  # bump when the export changes (names, opset): cached graphs are keyed by it


class NetworkRuntime(Protocol):
    name: str

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, ...]:
        """(B, C, H, W) uint8 and (B, M) float32 -> path offsets (B, K) m and target speed (B,) m/s,
        and for a network with spread heads their spread (B, 2) (ExpertNet.forward)."""
        ...


class TorchRuntime:
    name = "torch"

    def __init__(self, model: ExpertNet, device: torch.device | None = None) -> None:
        self.device = device or torch.device("cpu")
        # a copy on a GPU: the policy's own model stays on the CPU, where exports and hashes read it
        self.model = model if self.device.type == "cpu" else copy.deepcopy(model).to(self.device)

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, ...]:
        with torch.inference_mode():
            bev, meas = torch.from_numpy(bev_u8).to(self.device), torch.from_numpy(measurement).to(self.device)
            outputs = self.model(bev, meas)
        return tuple(o.cpu().numpy() for o in outputs)


def _network_source(model: ExpertNet) -> bytes:
    """The code an exported graph is traced from: the network's module and this exporter. A graph
    keyed by weights alone outlived an edit of the forward pass (a speed decode changed in the
    code drove as before, from the cache)."""
    files = (sys.modules[type(model).__module__].__file__, __file__)
    return b"".join(Path(f).read_bytes() for f in files if f)


def _graph_key(model: ExpertNet, *inputs: bytes) -> str:
    """What names an exported graph: the network (config, weights and code), the exporter, and
    any further inputs (int8's calibration observations)."""
    key = hashlib.sha256(repr((model.config, torch.__version__, EXPORT_VERSION)).encode())
    key.update(_network_source(model))
    for name, tensor in model.state_dict().items():
        key.update(name.encode())
        key.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    for data in inputs:
        key.update(data)
    return key.hexdigest()[:24]


def _is_graph(data: bytes) -> bool:
    """Whether bytes load as an ONNX model (~20 ms, without optimising it): a damaged cache file
    must never reach a runtime (OpenVINO, handed garbage, tries every frontend and corrupted the
    process). ONNX Runtime rather than the `onnx` package, whose import alone takes ~1 s."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 4
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    try:
        ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    except Exception:  # noqa: BLE001 - ONNX Runtime raises its own types for each kind of damage
        return False
    return True


def _cached_graph(name: str, build: Callable[[], bytes]) -> bytes:
    """A graph from the disk cache, else built and stored there. A cached graph is used only if
    its bytes have the SHA-256 written beside it (a flipped byte in a weight still loads as a
    graph: only a checksum tells) and it loads; otherwise it is rebuilt."""
    path = cache_dir() / "onnx" / f"{name}.onnx"
    digest_path = path.with_name(f"{path.name}.sha256")
    with contextlib.suppress(OSError, UnicodeDecodeError):
        data = path.read_bytes()
        if digest_path.read_text().strip() == hashlib.sha256(data).hexdigest() and _is_graph(data):
            return data
    graph = build()
    with contextlib.suppress(OSError):  # a read-only cache only costs the next process a rebuild
        write_atomically(path, graph)
        write_atomically(digest_path, hashlib.sha256(graph).hexdigest().encode())
    return graph


def onnx_bytes(model: ExpertNet) -> bytes:
    """The model as an ONNX graph with a dynamic batch dimension, from the disk cache when this
    network was exported before (an export takes ~0.7 s, which every worker process paid)."""
    return _cached_graph(f"expert-{_graph_key(model)}", lambda: _export(model))


def _export(model: ExpertNet) -> bytes:
    c = model.config
    bev = torch.zeros(1, c.channels, c.height_px, c.width_px, dtype=torch.uint8)
    example = (bev, torch.zeros(1, c.measurement_size))
    buffer = io.BytesIO()
    batch = {0: "batch"}
    outputs = ["path_offsets_m", "speed_mps", *(["spread"] if c.spread_heads else [])]
    with warnings.catch_warnings():  # the tracer notes that the shape checks are constant in the graph
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model, example, buffer, input_names=["bev_u8", "measurements"], output_names=outputs,
            dynamic_axes={"bev_u8": batch, "measurements": batch, **{name: batch for name in outputs}},
            opset_version=17, dynamo=False,
        )  # fmt: skip
    return buffer.getvalue()


CUDA_PROVIDER = "CUDAExecutionProvider"


def onnx_has_cuda() -> bool:
    """Whether the installed ONNX Runtime has its CUDA provider (the onnxruntime-gpu wheel)."""
    import onnxruntime as ort

    return CUDA_PROVIDER in ort.get_available_providers()


class OnnxRuntime:
    name = "onnxruntime"

    def __init__(self, model: ExpertNet, threads: int | None = None, device: torch.device | None = None) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        # Idle pool threads would otherwise spin for the cores the simulator and clients need.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3
        providers: list = ["CPUExecutionProvider"]
        if device is not None and device.type == "cuda":
            providers.insert(0, (CUDA_PROVIDER, {"device_id": device.index or 0}))
        self.session = ort.InferenceSession(onnx_bytes(model), options, providers=providers)

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(self.session.run(None, {"bev_u8": bev_u8, "measurements": measurement}))


CALIBRATION_BATCH = 8
CALIBRATION_OBSERVATIONS = 128  # what `priboot train` writes beside a checkpoint
MAX_CALIBRATION_BYTES = 1 << 30  # 128 observations of the default BEV are 42 MB


def calibration_path(checkpoint: Path) -> Path:
    """Where a checkpoint's calibration observations lie: `NAME.calibration.npz` beside `NAME.pt`
    (`priboot train` writes them; the shipped checkpoint ships with its own)."""
    return checkpoint.with_suffix(".calibration.npz")


def copy_calibration(checkpoint: Path, copy: Path) -> None:
    """A checkpoint copy's calibration observations: the original's, written beside the copy
    (whole, then renamed); nothing where the original has none."""
    source = calibration_path(Path(checkpoint))
    if source.is_file():
        write_atomically(calibration_path(Path(copy)), source.read_bytes())


def _is_calibration(path: Path) -> bool:
    try:
        with np.load(path) as data:
            return {"bev_u8", "measurements"} <= set(data.files)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return False


CALIBRATION = OutputKind("int8 calibration observations (.npz)", _is_calibration)


def save_calibration(path: Path, bev_u8: np.ndarray, measurements: np.ndarray) -> None:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, bev_u8=np.ascontiguousarray(bev_u8, np.uint8),
                        measurements=np.ascontiguousarray(measurements, np.float32))  # fmt: skip
    write_atomically(path, buffer.getvalue())


def load_calibration(path: Path | str, config: ModelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Calibration observations (bev_u8, measurements) from an .npz, checked against the
    network's input shapes."""
    path = Path(path)
    try:
        data = read_npz(path, ("bev_u8", "measurements"), MAX_CALIBRATION_BYTES)
        bev = np.ascontiguousarray(data["bev_u8"], np.uint8)
        meas = np.ascontiguousarray(data["measurements"], np.float32)
    except NPZ_ERRORS as exc:  # missing, cut short, not an npz, a member larger than it holds
        raise PribootError(f"calibration {path}: not an .npz of bev_u8 and measurements ({exc})") from None
    try:
        check_inputs(config, bev.shape, meas.shape)
    except PribootError as exc:
        raise PribootError(f"calibration {path}: {exc}") from None
    if len(bev) < 1:
        raise PribootError(f"calibration {path}: holds no observations; the int8 calibration needs at least one")
    if not np.isfinite(meas).all():
        raise PribootError(f"calibration {path}: its measurements hold NaN or infinite values")
    problems = [(i, p) for i, row in enumerate(meas) if (p := LAYOUT.range_problem(row)) is not None]
    if problems:
        raise PribootError(f"calibration {path}: observation {problems[0][0]}: {problems[0][1]}")
    # int8 ranges calibrated on empty rasters drive off float (an all-zero set: 0.9 m, 3.4 m/s):
    # every observation must show road (the first channel of every preset: drivable or road)
    roadless = np.flatnonzero(~bev[:, 0].reshape(len(bev), -1).any(axis=1))
    if len(roadless):
        raise PribootError(f"calibration {path}: {len(roadless)} of its {len(bev)} BEVs show no road (observation "
                           f"{roadless[0]}); calibrate on observations of drives (priboot train writes them)")
    return bev, meas


def int8_graph(model: ExpertNet, calibration: tuple[np.ndarray, np.ndarray]) -> bytes:
    """The ONNX graph with its convolutions quantized to int8 (QDQ: per-channel weights,
    activations calibrated on the observations by ONNX Runtime's post-training quantizer), from
    the disk cache when this network was quantized on these observations before (~2 s)."""
    bev, meas = calibration
    key = _graph_key(model, bev.tobytes(), meas.tobytes())
    return _cached_graph(f"expert-int8-{key}", lambda: _quantize(model, calibration))


def _quantize(model: ExpertNet, calibration: tuple[np.ndarray, np.ndarray]) -> bytes:
    path_before = list(sys.path)
    try:
        from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    finally:  # onnxruntime.transformers appends its folder to sys.path; its metrics.py would shadow ours
        sys.path[:] = path_before
    bev, meas = calibration

    class Observations(CalibrationDataReader):
        def __init__(self) -> None:
            self.starts = iter(range(0, len(bev), CALIBRATION_BATCH))

        def get_next(self) -> dict[str, np.ndarray] | None:
            i = next(self.starts, None)
            end = None if i is None else i + CALIBRATION_BATCH
            return None if i is None else {"bev_u8": bev[i:end], "measurements": meas[i:end]}

    with tempfile.TemporaryDirectory(prefix="priboot-int8-") as tmp:
        float_path, int8_path = Path(tmp) / "float.onnx", Path(tmp) / "int8.onnx"
        float_path.write_bytes(onnx_bytes(model))
        # Only the convolutions: quantizing the heads clips large turns' waypoints to the
        # calibration range (measured: 9 m errors on the farthest waypoint).
        root = logging.getLogger()
        level, root.level = root.level, logging.ERROR  # its advice to pre-process is for other models
        try:
            quantize_static(
                str(float_path), str(int8_path), Observations(), quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True,
                op_types_to_quantize=["Conv"],
            )  # fmt: skip
        finally:
            root.setLevel(level)
        return int8_path.read_bytes()


class OpenVinoInt8Runtime:
    name = "openvino-int8"

    def __init__(
        self, model: ExpertNet, calibration: tuple[np.ndarray, np.ndarray], threads: int | None = None
    ) -> None:
        try:
            import openvino
        except ImportError:
            raise PribootError("the openvino-int8 runtime needs OpenVINO: pip install 'priboot[openvino]'") from None
        config = {
            "INFERENCE_NUM_THREADS": threads or torch.get_num_threads(),
            "INFERENCE_PRECISION_HINT": "f32",  # the float layers stay float (not bf16)
            "PERFORMANCE_HINT": "LATENCY",
        }
        with tempfile.TemporaryDirectory(prefix="priboot-int8-") as tmp:
            path = Path(tmp) / "int8.onnx"
            path.write_bytes(int8_graph(model, calibration))
            compiled = openvino.Core().compile_model(str(path), "CPU", config)
        self.request, self.outputs = compiled.create_infer_request(), len(compiled.outputs)

    def __call__(self, bev_u8: np.ndarray, measurement: np.ndarray) -> tuple[np.ndarray, ...]:
        self.request.infer({"bev_u8": bev_u8, "measurements": measurement})
        return tuple(self.request.get_output_tensor(i).data.copy() for i in range(self.outputs))


def default_runtime_name() -> str:
    name = os.environ.get(RUNTIME_ENV, DEFAULT_RUNTIME)
    if name not in RUNTIMES:
        raise PribootError(f"{RUNTIME_ENV}={name!r} is not a runtime; choose one of {', '.join(RUNTIMES)}")
    return name


def make_runtime(
    model: ExpertNet, name: str | None = None, calibration: tuple[np.ndarray, np.ndarray] | None = None,
    device: str = DEFAULT_DEVICE,
) -> NetworkRuntime:  # fmt: skip
    """The runtime `name` (None: the default) for an inference model (eval mode, see
    `for_inference`); `calibration` (BEV, measurements) observations are for int8. On a GPU
    (`device` cuda[:N]) the default is ONNX Runtime's CUDA provider where it is installed, else
    torch on the GPU."""
    where = torch_device(device)
    if where.type == "cuda":
        return _gpu_runtime(model, name, where)
    name = name or default_runtime_name()
    if name == "torch":
        return TorchRuntime(model)
    if name == "onnxruntime":
        return OnnxRuntime(model)
    if name == "openvino-int8":
        if calibration is None:
            raise PribootError(
                "the openvino-int8 runtime needs calibration observations for this checkpoint "
                "(--calibration: an .npz of bev_u8 and measurements recorded with its BEV preset)"
            )
        return OpenVinoInt8Runtime(model, calibration)
    raise PribootError(f"unknown expert runtime {name!r}; choose one of {', '.join(RUNTIMES)}")


def _gpu_runtime(model: ExpertNet, name: str | None, device: torch.device) -> NetworkRuntime:
    if name == "openvino-int8":
        raise PribootError(f"the openvino-int8 runtime runs on the CPU only; on --device {device} use torch or "
                           "onnxruntime")  # fmt: skip
    if name == "torch" or (name is None and not onnx_has_cuda()):
        return TorchRuntime(model, device)
    if not onnx_has_cuda():
        raise PribootError(f"--runtime onnxruntime on --device {device}: this ONNX Runtime has no CUDA provider "
                           "(pip install onnxruntime-gpu), or use --runtime torch")  # fmt: skip
    return OnnxRuntime(model, device=device)
