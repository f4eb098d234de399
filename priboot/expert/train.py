"""Training the expert: behaviour cloning on log samples, then bootstrapping rounds.

Read top to bottom: samples from the logs (train/validation split by log), epochs of AdamW on
a weighted L1 loss (waypoints in metres + target speed in m/s) with early stopping on the
validation loss, then `rounds` bootstrapping rounds (the current expert drives new routes in
the live world, the driver model labels what it saw, the samples join the training set, a few
more epochs). The best weights by validation loss are saved with everything needed to
reproduce and to serve them (priboot.expert.checkpoint), and a PNG of the curves beside them.
"""

from __future__ import annotations

import copy
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler
from tqdm import tqdm

from logs.errors import PribootError
from logs.mcap_log import log_files
from priboot.bev.config import BevConfig, preset
from priboot.expert.checkpoint import save_checkpoint
from priboot.expert.curves import curves_picture
from priboot.expert.features import MEASUREMENT_SIZE
from priboot.expert.model import ExpertNet, ModelConfig, multiply_adds_per_sample, parameter_count
from priboot.expert.resume import (
    FitProgress,
    Progress,
    TrainingState,
    fingerprint,
    history_dict,
    random_states,
    restore_random_states,
)
from priboot.expert.samples import (
    WAYPOINT_TIMES_S,
    Samples,
    decompress_raster,
    log_hash,
    samples_from_log,
)
from priboot.expert.train_args import SampleConfig, TrainArgs  # TrainArgs re-exported: train(TrainArgs(...))
from priboot.log_town import log_town_source
from priboot.png import write_png


class TrainingBatch(NamedTuple):
    """One sample as tensors, or a batch of them (the DataLoader collates the fields)."""

    bev_u8: torch.Tensor  # (B, C, H, W) uint8
    measurements: torch.Tensor  # (B, M)
    waypoints_m: torch.Tensor  # (B, K, 2), ego frame
    target_speed_mps: torch.Tensor  # (B,)
    weight: torch.Tensor  # (B,) the sample's weight in the loss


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
                             torch.from_numpy(s.waypoints[i]), torch.tensor(s.target_speed[i]),
                             torch.tensor(s.weight[i]))  # fmt: skip


def loss_terms(model: ExpertNet, batch: TrainingBatch, speed_weight: float) -> tuple[torch.Tensor, ...]:
    weight = batch.weight
    pred_wp, pred_speed = model(batch.bev_u8, batch.measurements)
    wp_err = (pred_wp - batch.waypoints_m).abs().mean(dim=(1, 2))
    speed_err = (pred_speed - batch.target_speed_mps).abs()
    total = ((wp_err + speed_weight * speed_err) * weight).sum() / weight.sum()
    return total, (wp_err * weight).sum() / weight.sum(), (speed_err * weight).sum() / weight.sum()


def _log_samples(job: tuple[Path, dict, dict]) -> Samples:
    path, bev, sample = job
    return samples_from_log(path, BevConfig.from_dict(bev), SampleConfig(**sample))


def build_samples(logs: list[Path], bev: BevConfig, config: SampleConfig, workers: int, desc: str) -> Samples:
    jobs = [(p, bev.to_dict(), asdict(config)) for p in logs]
    parts: list[Samples] = []
    bar = tqdm(total=len(jobs), desc=desc, unit="log")
    if workers <= 1 or len(jobs) == 1:
        for job in jobs:
            parts.append(_log_samples(job))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            for part in pool.map(_log_samples, jobs):  # in order: the same samples whatever the workers
                parts.append(part)
                bar.update()
    bar.close()
    return Samples.concat(parts) if parts else Samples.empty(MEASUREMENT_SIZE)


def split_logs(logs: list[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    if len(logs) < 2:
        raise PribootError(f"training needs at least 2 logs (one held out for validation), got {len(logs)}")
    order = np.random.default_rng(seed).permutation(len(logs))
    n_val = max(1, int(round(val_fraction * len(logs))))
    val = sorted(logs[i] for i in order[:n_val])
    return sorted(logs[i] for i in order[n_val:]), val


@dataclass
class History:
    train: list[float] = field(default_factory=list)
    val: list[float] = field(default_factory=list)
    val_waypoint_m: list[float] = field(default_factory=list)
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
    the progress is saved after every epoch and at the end, and an unfinished fit goes on."""
    drop_last = len(train) > args.batch_size
    dataset = SampleDataset(train, bev)
    # the shuffle draws from `generator` once per epoch and nothing else does, so a resumed fit
    # (whose loader is new) shuffles as the uninterrupted one would; the decompressing worker
    # needs no randomness and gets its base seed from a generator of its own
    loader = DataLoader(dataset, batch_size=args.batch_size, sampler=RandomSampler(dataset, generator=generator),
                        num_workers=1, generator=torch.Generator().manual_seed(args.seed), persistent_workers=True,
                        drop_last=drop_last)  # fmt: skip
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
        val, val_wp, val_speed = evaluate(model, val_loader, args.speed_loss_weight)
        history.train.append(total / max(count, 1))
        history.val.append(val)
        history.val_waypoint_m.append(val_wp)
        history.val_speed_mps.append(val_speed)
        tqdm.write(
            f"{label} epoch {epoch + 1}: train {total / max(count, 1):.3f}, val {val:.3f} (waypoints "
            f"{val_wp:.2f} m, speed {val_speed:.2f} m/s), {history.samples_per_s[-1]:.0f} samples/s"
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
    if run is not None:
        run.state.save(Progress(run.phase, True, model.state_dict(), history_dict(history), random_states(generator)))
    return best_state


def train(args: TrainArgs) -> dict:
    """Train and save a checkpoint; returns the checkpoint's metrics."""
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    torch.set_num_threads(args.threads)
    bev = preset(args.preset)
    logs = log_files(args.logs)
    if not logs:
        raise PribootError(f"{args.logs} holds no logs (*.mcap)")
    train_logs, val_logs = split_logs(logs, args.val_fraction, args.seed)
    towns = sorted({log_town_source(p) for p in logs})
    started = time.perf_counter()
    train_samples = build_samples(train_logs, bev, args.sample, args.render_workers, "rendering training logs")
    val_samples = build_samples(val_logs, bev, args.sample, args.render_workers, "rendering validation logs")
    if not len(train_samples) or not len(val_samples):
        raise PribootError(f"the logs in {args.logs} gave no samples (too short? at least 2.5 s each)")
    config = ModelConfig(len(bev.channels), *bev.size_px, MEASUREMENT_SIZE, len(WAYPOINT_TIMES_S))
    model = ExpertNet(config)
    tqdm.write(f"model: {parameter_count(model) / 1e6:.2f} M parameters, {multiply_adds_per_sample(model) / 1e6:.1f} M "
               f"multiply-adds per sample; {len(train_samples)} training and {len(val_samples)} validation samples "
               f"from {len(train_logs)} + {len(val_logs)} logs")  # fmt: skip
    generator = torch.Generator().manual_seed(args.seed)
    val_loader = DataLoader(SampleDataset(val_samples, bev), batch_size=256, shuffle=False)
    history = History()
    hashes = {p: log_hash(p) for p in logs}  # read once: for the run's fingerprint and the checkpoint's record
    state = TrainingState(args.out, fingerprint(args, list(hashes.values())))
    progress = state.load() if args.resume else None
    if progress is None:
        state.clear()
    if progress is not None:
        history = History(**{k: [tuple(m) if k == "markers" else m for m in v] for k, v in progress.history.items()})
        restore_random_states(progress.random_states, generator)
        model.load_state_dict(progress.model)
        tqdm.write(
            f"resuming from {state.dir}: phase {progress.phase} ({'done' if progress.phase_done else 'under way'})"
        )
    if progress is None or (progress.phase == 0 and not progress.phase_done):
        fit(model, train_samples, val_loader, bev, args, args.epochs, args.lr, history, generator, "behaviour cloning",
            FitRun(state, 0, progress.fit if progress is not None else None))  # fmt: skip
    if args.rounds:
        from priboot.expert.rounds import bootstrap_rounds

        train_samples = bootstrap_rounds(model, bev, train_samples, val_loader, towns, args, history, generator,
                                         state, progress)  # fmt: skip
    elapsed = time.perf_counter() - started
    val, val_wp, val_speed = evaluate(model, val_loader, args.speed_loss_weight)
    metrics = {
        "val_loss": val, "val_waypoint_l1_m": val_wp, "val_speed_l1_mps": val_speed,
        "train_samples": len(train_samples), "val_samples": len(val_samples), "train_time_s": elapsed,
        "parameters": parameter_count(model), "multiply_adds_per_sample": multiply_adds_per_sample(model),
        "train_samples_per_s": float(np.mean(history.samples_per_s)) if history.samples_per_s else 0.0,
    }  # fmt: skip
    data = [{"name": p.name, "sha256": hashes[p], "split": "val" if p in val_logs else "train"} for p in logs]
    train_args = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    save_checkpoint(args.out, model, bev, {
        "training_data": data, "towns": towns, "metrics": metrics, "train_args": train_args,
        "curves": {"train": history.train, "val": history.val, "val_waypoint_l1_m": history.val_waypoint_m,
                   "val_speed_l1_mps": history.val_speed_mps}, "rounds": history.rounds,
    })  # fmt: skip
    picture = curves_picture({"train loss": history.train, "validation loss": history.val},
                             f"{args.out.name}: weighted L1 (waypoints m + speed m/s)", history.markers)  # fmt: skip
    write_png(args.out.with_suffix(".png"), picture)
    return metrics
