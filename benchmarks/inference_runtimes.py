"""The expert network on the CPU runtimes made for this, against eager torch, in one run:
milliseconds per sample at batch 1 and 32 on one and two threads, and how far each one's
waypoints are from eager torch's on recorded observations.

    python benchmarks/inference_runtimes.py [--repeats 5] [--no-compile] [--checkpoint C.pt]

Runtimes: eager torch (the reference: the inference model, BatchNorm folded, channels-last);
torch.compile (inductor; its compile time is printed); ONNX Runtime, float; ONNX Runtime with
the convolutions quantized to int8 (static, QDQ, calibrated on the 128 observations shipped
beside the checkpoint); OpenVINO, float, bf16 and the same int8 graph. The observations
compared are `tests/fixtures/expert_inputs.npz` (32 from the default job's routes).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from priboot.expert.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from priboot.expert.model import for_inference
from priboot.expert.runtime import (
    OnnxRuntime,
    OpenVinoInt8Runtime,
    TorchRuntime,
    calibration_path,
    int8_graph,
    load_calibration,
    onnx_bytes,
)

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "expert_inputs.npz"


def ms_per_sample(run, bev: np.ndarray, meas: np.ndarray, batch: int, repeats: int) -> float:
    x, m = np.ascontiguousarray(np.resize(bev, (batch, *bev.shape[1:]))), np.resize(meas, (batch, meas.shape[1]))
    for _ in range(5):
        run(x, m)
    calls = max(1, 128 // batch)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            run(x, m)
        best = min(best, (time.perf_counter() - t) / (calls * batch))
    return best * 1e3


def openvino_float(graph_path: str, threads: int, precision: str):
    import openvino

    config = {"INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": precision, "PERFORMANCE_HINT": "LATENCY"}
    request = openvino.Core().compile_model(graph_path, "CPU", config).create_infer_request()

    def run(bev, meas):
        request.infer({"bev_u8": bev, "measurements": meas})
        return request.get_output_tensor(0).data.copy(), request.get_output_tensor(1).data.copy()

    return run


def ort_int8(model, calibration, threads: int):
    """ONNX Runtime on the int8 graph the openvino-int8 runtime builds."""
    import onnxruntime as ort

    graph = int8_graph(model, calibration)
    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    session = ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])
    return lambda bev, meas: session.run(None, {"bev_u8": bev, "measurements": meas})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-compile", action="store_true", help="leave torch.compile out (it compiles for ~20 s)")
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=DEFAULT_CHECKPOINT,
        help="the checkpoint to time (default: the shipped one); its calibration lies beside it",
    )
    args = parser.parse_args()
    model, _, _ = load_checkpoint(args.checkpoint)
    fast = for_inference(model)
    data = np.load(FIXTURE)
    bev, meas = data["bev_u8"], data["measurements"]
    calibration = load_calibration(calibration_path(args.checkpoint), model.config)
    reference = TorchRuntime(fast)(bev, meas)[0]
    with tempfile.TemporaryDirectory() as tmp:
        graph = Path(tmp) / "expert.onnx"
        graph.write_bytes(onnx_bytes(fast))
        print(f"{'runtime':<24} {'threads':>7} {'batch 1 ms':>10} {'batch 32 ms':>11} {'max |dwp| m':>11}")
        for threads in (1, 2):
            torch.set_num_threads(threads)
            runtimes = {"torch eager": TorchRuntime(fast)}
            if not args.no_compile:
                t = time.perf_counter()
                compiled = torch.compile(fast)
                runtimes["torch.compile"] = TorchRuntime(compiled)
                runtimes["torch.compile"](bev[:1], meas[:1])
                print(f"  (torch.compile took {time.perf_counter() - t:.1f} s on {threads} thread(s))")
            runtimes["onnxruntime float"] = OnnxRuntime(fast, threads)
            runtimes["onnxruntime int8"] = ort_int8(fast, calibration, threads)
            runtimes["openvino float"] = openvino_float(str(graph), threads, "f32")
            runtimes["openvino bf16"] = openvino_float(str(graph), threads, "bf16")
            runtimes["openvino int8"] = OpenVinoInt8Runtime(fast, calibration, threads)
            for name, run in runtimes.items():
                one, many = (ms_per_sample(run, bev, meas, b, args.repeats) for b in (1, 32))
                error = float(np.abs(np.asarray(run(bev, meas)[0]) - reference).max())
                print(f"{name:<24} {threads:>7} {one:>10.3f} {many:>11.3f} {error:>11.4f}", flush=True)


if __name__ == "__main__":
    main()
