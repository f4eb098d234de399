"""Fitting the expert's spread heads onto a trained checkpoint: its uncertainty, for a learner's gate.

The network is frozen. What the heads read (by default the conv trunk's map with the
measurements' encoding) is computed once for every sample of the logs, then K heads of its own
(path offsets and target speed, as the driving heads; by default each with a hidden layer of 16) are
fitted on it, each head on
its own bootstrap of the samples (every sample weighted by a Poisson(1) count per head) from its
own initialisation. Where the logs teach a state well, the heads agree; where they do not, they
disagree: their standard deviation is the spread (ExpertNet.forward). What drives is unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from logs.errors import PribootError
from logs.mcap_log import log_files
from priboot.bev.config import BevConfig
from priboot.expert.checkpoint import load_checkpoint, record_extra, save_checkpoint
from priboot.expert.model import MAX_SPREAD_HEADS, MAX_SPREAD_HIDDEN, SPREAD_INPUTS, ExpertNet
from priboot.expert.runtime import copy_calibration
from priboot.expert.samples import Samples, decompress_raster
from priboot.expert.train_args import SampleConfig

FEATURE_BATCH = 256


@dataclass(frozen=True)
class SpreadArgs:
    # the defaults measured best (BENCHMARKS.md: AUROC 0.790 for the validation suite's
    # infractions, against 0.745 with a hidden layer of 64 and 0.562 for linear heads on the
    # fused features)
    heads: int = 8
    input: str = "trunk"  # ModelConfig.spread_input
    hidden: int = 16  # ModelConfig.spread_hidden
    epochs: int = 15
    batch_size: int = 512
    lr: float = 1e-3
    seed: int = 0
    workers: int = 2

    def __post_init__(self) -> None:
        if not 2 <= self.heads <= MAX_SPREAD_HEADS:
            raise PribootError(f"--heads must be 2..{MAX_SPREAD_HEADS} (a spread needs two), got {self.heads}")
        if self.input not in SPREAD_INPUTS:
            raise PribootError(f"--input must be one of {', '.join(SPREAD_INPUTS)}, got {self.input!r}")
        if not 0 <= self.hidden <= MAX_SPREAD_HIDDEN:
            raise PribootError(f"--hidden must be 0..{MAX_SPREAD_HIDDEN}, got {self.hidden}")
        if self.epochs < 1 or self.batch_size < 1 or self.workers < 1:
            raise PribootError("--epochs, --batch-size and --workers must be >= 1")
        if not (np.isfinite(self.lr) and self.lr > 0):
            raise PribootError(f"--lr must be a finite number > 0, got {self.lr}")


def sample_features(model: ExpertNet, samples: Samples, bev: BevConfig) -> torch.Tensor:
    """(N, F) what the spread heads read (ModelConfig.spread_input), for every sample, from the
    frozen network."""
    out = []
    with torch.inference_mode():
        for start in tqdm(range(0, len(samples), FEATURE_BATCH), desc="features", unit="batch"):
            rows = range(start, min(start + FEATURE_BATCH, len(samples)))
            rasters = torch.from_numpy(np.stack([decompress_raster(samples.rasters[i], bev) for i in rows]))
            out.append(model.spread_features(rasters, torch.from_numpy(samples.measurements[rows.start : rows.stop])))
    return torch.cat(out)


def with_spread_heads(model: ExpertNet, args: SpreadArgs) -> ExpertNet:
    """A copy of `model` with `args.heads` new, unfitted spread heads (each from its own start)."""
    torch.manual_seed(args.seed)
    config = replace(model.config, spread_heads=args.heads, spread_input=args.input, spread_hidden=args.hidden)
    fitted = ExpertNet(config).eval()
    driving = {k: v for k, v in model.state_dict().items() if not k.startswith(("spread_head.", "spread_bank."))}
    fitted.load_state_dict(driving, strict=False)  # every weight but the new heads'
    if not args.hidden:  # linear heads: each its own start (a bank draws its own)
        head = fitted.spread_head
        torch.nn.init.normal_(head.weight, std=1.0 / np.sqrt(head.in_features))
        torch.nn.init.normal_(head.bias, std=0.1)
    return fitted


def fit_spread_heads(fitted: ExpertNet, features: torch.Tensor, samples: Samples, args: SpreadArgs) -> ExpertNet:
    """`fitted`'s spread heads (with_spread_heads) fitted on `features` (its sample_features)."""
    n = len(samples)
    rng = np.random.default_rng(args.seed)
    counts = torch.from_numpy(rng.poisson(1.0, (n, args.heads)).astype(np.float32))  # each head's bootstrap
    weight = torch.from_numpy(samples.weight.astype(np.float32))[:, None] * counts
    offsets = torch.from_numpy(samples.path_offsets.astype(np.float32))
    speed = torch.from_numpy(samples.target_speed.astype(np.float32))
    optimiser = torch.optim.AdamW(fitted.spread_parameters(), lr=args.lr, weight_decay=1e-4)
    for _ in tqdm(range(args.epochs), desc="spread heads", unit="epoch"):
        for rows in torch.from_numpy(rng.permutation(n)).split(args.batch_size):
            offsets_k, speed_k = fitted.spread_outputs(features[rows])
            path_l1 = (offsets_k - offsets[rows, None]).abs().mean(dim=2)  # (B, heads) m
            speed_l1 = (speed_k - speed[rows, None]).abs()  # m/s: weighed 1:1 with metres, as the training's loss
            loss = ((path_l1 + speed_l1) * weight[rows]).sum() / weight[rows].sum().clamp_min(1.0)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
    return fitted.eval()


def spread_checkpoint(checkpoint: Path, logs: Path, out: Path, args: SpreadArgs) -> dict[str, float]:
    """Fit spread heads onto `checkpoint` from the logs' samples (drawn as its training drew them)
    and write the result to `out` (with the calibration observations beside it)."""
    from priboot.expert.train import build_samples  # heavy: the training pipeline

    model, bev, record = load_checkpoint(checkpoint)
    paths = log_files(logs)
    if not paths:
        raise PribootError(f"{logs}: no logs (.mcap) to fit spread heads on")
    started = time.perf_counter()
    saved = (record.get("train_args") or {}).get("sample")
    sample_config = SampleConfig(**saved) if isinstance(saved, dict) else SampleConfig()
    samples = build_samples(paths, bev, sample_config, args.workers, "samples")
    fitted = with_spread_heads(model, args)
    fitted = fit_spread_heads(fitted, sample_features(fitted, samples, bev), samples, args)
    extra = record_extra(record)
    extra["spread_fit"] = {"logs": str(logs), "samples": len(samples), "heads": args.heads, "input": args.input,
                           "hidden": args.hidden, "epochs": args.epochs,
                           "seed": args.seed, "from": Path(checkpoint).name}  # fmt: skip
    save_checkpoint(out, fitted, bev, extra)
    copy_calibration(checkpoint, out)
    return {"samples": float(len(samples)), "minutes": (time.perf_counter() - started) / 60}
