"""Training the expert: behaviour cloning on log samples, then bootstrapping rounds.

Read top to bottom: samples from the logs (train/validation split by log), epochs of AdamW on
a weighted L1 loss (path offsets in metres + target speed in m/s) with early stopping on the
validation loss, then `rounds` bootstrapping rounds (the current expert drives new routes in
the live world, the driver model labels what it saw, the samples join the training set, a few
more epochs). The best weights by validation loss are saved with everything needed to
reproduce and to serve them (priboot.expert.checkpoint), and a PNG of the curves beside them.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from logs.errors import PribootError
from logs.mcap_log import log_files
from priboot.bev.config import BevConfig, preset
from priboot.expert.checkpoint import save_checkpoint
from priboot.expert.curves import curves_picture
from priboot.expert.device import torch_device
from priboot.expert.features import MEASUREMENT_SIZE
from priboot.expert.fit import FitRun, History, SampleDataset, evaluate, fit
from priboot.expert.model import ExpertNet, ModelConfig, multiply_adds_per_sample, parameter_count
from priboot.expert.path import PATH_POINTS
from priboot.expert.resume import (
    TrainingState,
    fingerprint,
    restore_random_states,
)
from priboot.expert.rounds import bootstrap_rounds
from priboot.expert.runtime import CALIBRATION_OBSERVATIONS, calibration_path, save_calibration
from priboot.expert.samples import SPEED_PROFILE_TIMES_S, Samples, decompress_raster, log_hash, samples_from_log
from priboot.expert.train_args import SampleConfig, TrainArgs  # TrainArgs re-exported: train(TrainArgs(...))
from priboot.map.log_town import log_town_source
from priboot.report.png import write_png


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


def _save_calibration(checkpoint: Path, samples: Samples, bev: BevConfig) -> None:
    """CALIBRATION_OBSERVATIONS evenly spread over the training set (the logs' and the rounds'),
    beside the checkpoint: what its int8 runtime calibrates on."""
    rows = np.linspace(0, len(samples) - 1, min(CALIBRATION_OBSERVATIONS, len(samples))).round().astype(int)
    rasters = np.stack([decompress_raster(samples.rasters[i], bev) for i in rows])
    save_calibration(calibration_path(checkpoint), rasters, samples.measurements[rows])


def split_logs(logs: list[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    if len(logs) < 2:
        raise PribootError(f"training needs at least 2 logs (one held out for validation), got {len(logs)}")
    order = np.random.default_rng(seed).permutation(len(logs))
    n_val = max(1, int(round(val_fraction * len(logs))))
    val = sorted(logs[i] for i in order[:n_val])
    return sorted(logs[i] for i in order[n_val:]), val


def train(args: TrainArgs) -> dict:
    """Train and save a checkpoint; returns the checkpoint's metrics."""
    torch_device(args.device)  # a GPU that is not here is refused before the logs are rendered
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
    profile_points = len(SPEED_PROFILE_TIMES_S) if args.speed_profile else 0
    config = ModelConfig(len(bev.channels), *bev.size_px, MEASUREMENT_SIZE, PATH_POINTS,
                         speed_profile_points=profile_points, speed_classes=args.speed_classes,
                         stop_point=args.stop_point)  # fmt: skip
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

        train_samples = bootstrap_rounds(model, bev, train_samples, val_loader, towns, args, history, generator,
                                         state, progress)  # fmt: skip
    elapsed = time.perf_counter() - started
    val, val_path, val_speed = evaluate(model, val_loader, args.speed_loss_weight)
    metrics = {
        "val_loss": val, "val_path_l1_m": val_path, "val_speed_l1_mps": val_speed,
        "train_samples": len(train_samples), "val_samples": len(val_samples), "train_time_s": elapsed,
        "parameters": parameter_count(model), "multiply_adds_per_sample": multiply_adds_per_sample(model),
        "train_samples_per_s": float(np.mean(history.samples_per_s)) if history.samples_per_s else 0.0,
    }  # fmt: skip
    data = [{"name": p.name, "sha256": hashes[p], "split": "val" if p in val_logs else "train"} for p in logs]
    train_args = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    save_checkpoint(args.out, model, bev, {
        "training_data": data, "towns": towns, "metrics": metrics, "train_args": train_args,
        "curves": {"train": history.train, "val": history.val, "val_path_l1_m": history.val_path_m,
                   "val_speed_l1_mps": history.val_speed_mps}, "rounds": history.rounds,
    })  # fmt: skip
    _save_calibration(args.out, train_samples, bev)
    terms = ("path offsets m + speed m/s" + (" + speed profile m/s" if args.speed_profile else "")
             + (" + stop point" if args.stop_point else ""))  # fmt: skip
    picture = curves_picture({"train loss": history.train, "validation loss": history.val},
                             f"{args.out.name}: weighted L1 ({terms})", history.markers)  # fmt: skip
    write_png(args.out.with_suffix(".png"), picture)
    return metrics
