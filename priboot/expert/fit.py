"""One fit of the expert's network: epochs of AdamW on a weighted L1 loss (path offsets in metres
+ target speed in m/s) with early stopping on the validation loss, its progress saved for
resuming. Behaviour cloning (priboot.expert.train) and each bootstrapping round
(priboot.expert.rounds) run it.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset, RandomSampler
from tqdm import tqdm

from priboot.bev.config import BevConfig
from priboot.expert.device import torch_device
from priboot.expert.model import STOP_POINT_SCALE_M, ExpertNet, speed_class_targets
from priboot.expert.resume import FitProgress, Progress, TrainingState, history_dict, random_states
from priboot.expert.samples import TARGET_SPEED_INDEX, Samples, decompress_raster
from priboot.expert.train_args import TrainArgs


class TrainingBatch(NamedTuple):
    """One sample as tensors, or a batch of them (the DataLoader collates the fields)."""

    bev_u8: torch.Tensor  # (B, C, H, W) uint8
    measurements: torch.Tensor  # (B, M)
    path_offsets_m: torch.Tensor  # (B, K) lateral offsets from the route's centre line
    speed_profile_mps: torch.Tensor  # (B, P) speeds at SPEED_PROFILE_TIMES_S ahead
    weight: torch.Tensor  # (B,) the sample's weight in the loss
    stop_m: torch.Tensor  # (B,) the stop point m ahead, NO_STOP_M, or NaN (no label)


class SampleDataset(Dataset):
    """Samples as TrainingBatch tensors."""

    def __init__(self, samples: Samples, bev: BevConfig) -> None:
        self.samples, self.bev = samples, bev

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> TrainingBatch:
        s = self.samples
        raster = decompress_raster(s.rasters[i], self.bev).copy()
        return TrainingBatch(torch.from_numpy(raster), torch.from_numpy(s.measurements[i]),
                             torch.from_numpy(s.path_offsets[i]), torch.from_numpy(s.speed_profile[i]),
                             torch.tensor(s.weight[i]), torch.tensor(s.stop_m[i]))  # fmt: skip


def on_device(batch: TrainingBatch, device: torch.device) -> TrainingBatch:
    return batch if device.type == "cpu" else TrainingBatch(*(t.to(device, non_blocking=True) for t in batch))


def loss_terms(model: ExpertNet, batch: TrainingBatch, speed_weight: float) -> tuple[torch.Tensor, ...]:
    batch = on_device(batch, next(model.parameters()).device)
    weight = batch.weight
    bev = batch.bev_u8.contiguous(memory_format=torch.channels_last)  # as fit's weights (see there)
    pred_path, pred_speed, pred_profile, classes, stop = model.forward_training(bev, batch.measurements)
    path_err = (pred_path - batch.path_offsets_m).abs().mean(dim=1)
    target = batch.speed_profile_mps[:, TARGET_SPEED_INDEX]
    speed_err = (pred_speed - target).abs()
    if classes is None:
        per_sample = path_err + speed_weight * speed_err
    else:  # cross-entropy of the class (the brake class below 1 m/s) + L1 of the true class's residual
        logits, residuals = classes
        centres = model.speed_centres_mps
        true = speed_class_targets(target, centres)
        residual_err = (residuals.gather(1, true[:, None]).squeeze(1) - (target - centres[true])).abs()
        per_sample = path_err + speed_weight * (F.cross_entropy(logits, true, reduction="none") + residual_err)
    if pred_profile is not None:  # the auxiliary head: the whole profile, weighed as the target speed
        per_sample = per_sample + speed_weight * (pred_profile - batch.speed_profile_mps).abs().mean(dim=1)
    if stop is not None:
        per_sample = per_sample + speed_weight * stop_point_loss(*stop, batch.stop_m)
    total = (per_sample * weight).sum() / weight.sum()
    return total, (path_err * weight).sum() / weight.sum(), (speed_err * weight).sum() / weight.sum()


def stop_point_loss(logit: torch.Tensor, predicted_m: torch.Tensor, label_m: torch.Tensor) -> torch.Tensor:
    """(B,) the stop-point head's loss: the cross-entropy of whether the car must stand, plus
    the L1 of where (in STOP_POINT_SCALE_M) where it must; 0 for samples without a label."""
    known = ~torch.isnan(label_m)
    must_stand = (label_m >= 0.0) & known
    bce = F.binary_cross_entropy_with_logits(logit, must_stand.float(), reduction="none")
    where = (predicted_m - label_m.nan_to_num(0.0)).abs() / STOP_POINT_SCALE_M
    return torch.where(known, bce, 0.0) + torch.where(must_stand, where, 0.0)


@dataclass
class History:
    train: list[float] = field(default_factory=list)
    val: list[float] = field(default_factory=list)
    val_path_m: list[float] = field(default_factory=list)
    val_speed_mps: list[float] = field(default_factory=list)
    markers: list[tuple[int, str]] = field(default_factory=list)
    rounds: list[dict] = field(default_factory=list)
    samples_per_s: list[float] = field(default_factory=list)


def evaluate(model: ExpertNet, loader: DataLoader, speed_weight: float) -> tuple[float, float, float]:
    model.eval()
    sums, n = np.zeros(3), 0.0
    with torch.no_grad():
        for batch in loader:
            w = float(batch.weight.sum())
            sums += np.array([float(t) for t in loss_terms(model, batch, speed_weight)]) * w
            n += w
    return tuple(sums / max(n, 1e-9))  # type: ignore[return-value]


@dataclass
class FitRun:
    """Where a fit saves its progress: the run's state, the phase it is, where it starts from."""

    state: TrainingState
    phase: int
    start: FitProgress | None = None


def fit(model: ExpertNet, train: Samples, val_loader: DataLoader, bev: BevConfig, args: TrainArgs, epochs: int,
        lr: float, history: History, generator: torch.Generator, label: str,
        run: FitRun | None = None) -> dict:  # fmt: skip
    """Epochs with early stopping; returns the best state dict (by validation loss). With `run`,
    the progress is saved after every epoch and at the end, and an unfinished fit goes on.
    The convolutions run channels-last, inputs and weights (1.2-1.6x the samples/s of NCHW on
    2 threads, measured; the same function to float rounding). bf16 autocast was measured 6x
    slower on a CPU without AMX and is not used. On `args.device` (a GPU); the model comes back
    on the CPU, where the rounds drive it and the checkpoint is saved from."""
    device = torch_device(args.device)
    model.to(device, memory_format=torch.channels_last)
    drop_last = len(train) > args.batch_size
    dataset = SampleDataset(train, bev)
    # the shuffle draws from `generator` once per epoch and nothing else does, so a resumed fit
    # (whose loader is new) shuffles as the uninterrupted one would; the decompressing worker
    # needs no randomness and gets its base seed from a generator of its own
    loader = DataLoader(dataset, batch_size=args.batch_size, sampler=RandomSampler(dataset, generator=generator),
                        num_workers=1, generator=torch.Generator().manual_seed(args.seed), persistent_workers=True,
                        drop_last=drop_last, pin_memory=device.type == "cuda")  # fmt: skip
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=args.weight_decay)
    steps = epochs * len(loader)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda k: 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps))
    )
    best_state, best_val, stale, first = copy.deepcopy(model.state_dict()), math.inf, 0, 0
    start = run.start if run is not None else None
    if start is not None:
        model.load_state_dict(start.model)
        optimizer.load_state_dict(start.optimizer)
        scheduler.load_state_dict(start.scheduler)
        best_state, best_val, stale, first = start.best_state, start.best_val, start.stale, start.epochs_done
        tqdm.write(f"{label}: resuming after epoch {first}")
    for epoch in range(first, epochs):
        model.train()
        total, count, started = 0.0, 0, time.perf_counter()
        bar = tqdm(loader, desc=f"{label} epoch {epoch + 1}/{epochs}", unit="batch", leave=False)
        for batch in bar:
            loss, _, _ = loss_terms(model, batch, args.speed_loss_weight)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            total += loss.item() * len(batch.weight)
            count += len(batch.weight)
            bar.set_postfix(loss=f"{total / count:.3f}")
        history.samples_per_s.append(count / (time.perf_counter() - started))
        val, val_path, val_speed = evaluate(model, val_loader, args.speed_loss_weight)
        history.train.append(total / max(count, 1))
        history.val.append(val)
        history.val_path_m.append(val_path)
        history.val_speed_mps.append(val_speed)
        tqdm.write(
            f"{label} epoch {epoch + 1}: train {total / max(count, 1):.3f}, val {val:.3f} (path "
            f"{val_path:.2f} m, speed {val_speed:.2f} m/s), {history.samples_per_s[-1]:.0f} samples/s"
        )
        if val < best_val - 1e-4:
            best_val, stale, best_state = val, 0, copy.deepcopy(model.state_dict())
        else:
            stale += 1
        if stale >= args.patience:
            tqdm.write(f"{label}: stopping early, validation loss has not improved for {stale} epochs")
            break
        if run is not None and epoch + 1 < epochs:
            progress = FitProgress(epoch + 1, model.state_dict(), optimizer.state_dict(), scheduler.state_dict(),
                                   best_state, best_val, stale)  # fmt: skip
            run.state.save(Progress(run.phase, False, model.state_dict(), history_dict(history),
                                    random_states(generator), progress))  # fmt: skip
    model.load_state_dict(best_state)
    model.to("cpu")
    best_state = {k: v.cpu() for k, v in best_state.items()}
    if run is not None:
        run.state.save(Progress(run.phase, True, model.state_dict(), history_dict(history), random_states(generator)))
    return best_state
