"""The expert's network on the CPU and on a GPU, in one run: training samples/s (forward,
backward and an AdamW step on batches of the shipped checkpoint's input shapes) and served
actions/s (ExpertPolicy.predict at batch 32, the batch a server reaches with 32 clients).

    python benchmarks/gpu.py [--seconds 10] [--threads 2]

Without a GPU it prints the CPU's rows and says that no GPU was here. Inputs are the recorded
observations of tests/fixtures/expert_inputs.npz, repeated to the batch.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from priboot.expert.checkpoint import load_checkpoint
from priboot.expert.device import device_label, torch_device
from priboot.expert.policy import ExpertPolicy
from priboot.report.table import format_table

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "expert_inputs.npz"


def batch_of(data: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    bev, meas = data["bev_u8"], data["measurements"]
    return np.ascontiguousarray(np.resize(bev, (n, *bev.shape[1:]))), np.resize(meas, (n, meas.shape[1]))


def training_samples_per_s(device: torch.device, bev: np.ndarray, meas: np.ndarray, seconds: float) -> float:
    model, _, _ = load_checkpoint(None)
    model = model.train().to(device, memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    x = torch.from_numpy(bev).to(device).contiguous(memory_format=torch.channels_last)
    m = torch.from_numpy(meas).to(device)

    def step() -> None:
        path, speed, *_ = model.forward_training(x, m)
        loss = path.abs().mean() + speed.abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return _rate(step, len(bev), seconds, device)


def served_actions_per_s(device: torch.device, bev: np.ndarray, meas: np.ndarray, seconds: float) -> float:
    policy = ExpertPolicy.load(device=str(device))
    return _rate(lambda: policy.predict(bev, meas), len(bev), seconds, device)


def _rate(step, per_step: int, seconds: float, device: torch.device) -> float:  # noqa: ANN001 - a callable
    for _ in range(3):  # warm-up: kernels chosen, graphs built
        step()
    done, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        step()
        done += per_step
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return done / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds per figure (default 10)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    parser.add_argument("--train-batch", type=int, default=64, help="training batch (default 64, priboot train's)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with np.load(FIXTURE) as data:
        inputs = {k: data[k] for k in ("bev_u8", "measurements")}
    devices = [torch_device("cpu")] + ([torch_device("cuda")] if torch.cuda.is_available() else [])
    rows = []
    for device in devices:
        train = training_samples_per_s(device, *batch_of(inputs, args.train_batch), args.seconds)
        serve = served_actions_per_s(device, *batch_of(inputs, 32), args.seconds)
        rows.append([device_label(device), f"{train:.0f}", f"{serve:.0f}"])
    print(format_table(["device", f"training samples/s (batch {args.train_batch})", "actions/s (batch 32)"], rows))
    if len(devices) == 1:
        print(f"no GPU here (torch {torch.__version__}): the CPU's figures only, {args.threads} threads")


if __name__ == "__main__":
    main()
