"""Resumable training: `priboot train --resume` goes on where an interrupted run stopped.

Beside the checkpoint, `<out>.state/` holds:
- `progress.pt`: the phase (0 = behaviour cloning, r = bootstrapping round r), whether that
  phase's fit is done, and for a fit under way the completed epochs with the model, optimizer,
  learning-rate schedule, best weights so far, the early-stopping count, the loss history and
  every random state (torch, numpy, the shuffling generator); written after every epoch and at
  every phase's end, under a temporary name and renamed, so a kill leaves the last one whole;
- `round-<r>.npz`: each round's labelled samples, written as soon as the round's drives end,
  so a resumed run never drives a round again.

A resumed run continues bit for bit where the interrupted one would have gone (the samples of
the logs are rendered again: they are a function of the logs and the seed). The run's
fingerprint (every training argument but the output, the thread and worker counts and the
number of rounds and the rounds' scenario kinds, and the logs' sha256) must match: `--rounds`
may grow, so a finished run can be given more rounds until its closed-loop score levels off, and
`--round-scenarios` may change, so that rounds not yet driven meet scenarios (a curriculum:
scenario-free rounds first; each round's report in the history names the kinds it met).
"""

from __future__ import annotations

import io
import pickle
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from logs.atomic import write_atomically, zip_damage
from logs.errors import PribootError
from logs.npz import NPZ_ERRORS, read_npz
from priboot.expert.samples import Samples

if TYPE_CHECKING:
    from priboot.expert.fit import History
    from priboot.expert.train_args import TrainArgs

ROUND_ARRAYS = ("rasters", "raster_lengths", "measurements", "path_offsets", "speed_profile", "weight", "perturbed",
                "perturbation")  # fmt: skip
MAX_ROUND_BYTES = 4 << 30  # a round of 8 routes is ~100 MB
STATE_VERSION = 4  # 2: path offsets (priboot.expert.path) instead of waypoints; 3: speed profiles; 4: weights_only
_NOT_FINGERPRINTED = ("out", "threads", "device", "render_workers", "rounds", "round_scenarios", "resume")


def state_dir(out: Path) -> Path:
    return out.with_name(out.name + ".state")


def fingerprint(args: TrainArgs, log_hashes: list[str]) -> dict[str, Any]:
    """What makes two runs the same run."""
    fields = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items() if k not in _NOT_FINGERPRINTED}
    return {"args": fields, "logs": sorted(log_hashes)}


@dataclass
class FitProgress:
    """An unfinished fit after `epochs_done` epochs."""

    epochs_done: int
    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any]
    scheduler: dict[str, Any]
    best_state: dict[str, torch.Tensor]
    best_val: float
    stale: int


@dataclass
class Progress:
    phase: int  # 0: behaviour cloning; r: bootstrapping round r
    phase_done: bool
    model: dict[str, torch.Tensor]  # the weights at the save
    history: dict[str, Any]
    random_states: dict[str, Any]
    fit: FitProgress | None = None
    fingerprint: dict[str, Any] = field(default_factory=dict)


def random_states(generator: torch.Generator) -> dict[str, Any]:
    """Every random state as tensors and plain values, so that the state loads with
    `weights_only=True` (numpy's key array becomes a tensor)."""
    name, keys, position, has_gauss, gauss = np.random.get_state()
    return {"torch": torch.get_rng_state(), "python": random.getstate(), "generator": generator.get_state(),
            "numpy": [str(name), torch.from_numpy(keys.astype(np.int64)), int(position), int(has_gauss),
                      float(gauss)]}  # fmt: skip


def restore_random_states(states: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(states["torch"])
    name, keys, position, has_gauss, gauss = states["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), position, has_gauss, gauss))
    random.setstate(states["python"])
    generator.set_state(states["generator"])


def _loadable(value: Any) -> Any:
    """`value` with numpy scalars and arrays made Python values and tensors: what
    `torch.load(weights_only=True)` reads back (tuples stay tuples, for random.setstate)."""
    if isinstance(value, dict):
        return {k: _loadable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_loadable(v) for v in value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value.copy())
    return value


class TrainingState:
    """The state directory of one training run."""

    def __init__(self, out: Path, run_fingerprint: dict[str, Any]) -> None:
        self.dir = state_dir(Path(out))
        self.fingerprint = run_fingerprint

    def clear(self) -> None:
        """A fresh run: forget an earlier run's progress and round samples."""
        for path in [self.dir / "progress.pt", *self.dir.glob("round-*.npz")]:
            path.unlink(missing_ok=True)

    def save(self, progress: Progress) -> None:
        progress.fingerprint = self.fingerprint
        self.dir.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()
        torch.save(_loadable({"version": STATE_VERSION, **asdict(progress)}), buffer)
        write_atomically(self.dir / "progress.pt", buffer.getvalue())

    def load(self) -> Progress:
        path = self.dir / "progress.pt"
        if not path.is_file():
            raise PribootError(f"--resume: no training state at {path} (a run writes it after its first epoch)")
        damage = zip_damage(path)
        if damage is not None:
            raise PribootError(f"training state {path} is damaged: {damage}; train without --resume to start afresh")
        try:  # tensors and plain values only: a state file is bytes anyone could have put there
            data = torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError:
            raise PribootError(f"training state {path} holds objects other than tensors and plain values (not "
                               "written by this priboot); refused unread, since loading it could run code: train "
                               "without --resume to start afresh") from None  # fmt: skip
        except (RuntimeError, EOFError, ValueError, OSError) as exc:
            raise PribootError(f"training state {path} cannot be read: {str(exc).splitlines()[0]}") from None
        if not isinstance(data, dict) or data.get("version") != STATE_VERSION:
            raise PribootError(f"training state {path} is not a version-{STATE_VERSION} priboot training state")
        if data.get("fingerprint") != self.fingerprint:
            raise PribootError(
                f"training state {path} is from another run (other arguments or logs); "
                "train without --resume to start afresh"
            )
        fit = data.get("fit")
        return Progress(
            phase=int(data["phase"]), phase_done=bool(data["phase_done"]), model=data["model"],
            history=data["history"], random_states=data["random_states"],
            fit=FitProgress(**fit) if fit else None, fingerprint=data["fingerprint"],
        )  # fmt: skip

    def round_path(self, r: int) -> Path:
        return self.dir / f"round-{r}.npz"

    def save_round(self, r: int, samples: Samples) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        lengths = np.array([len(b) for b in samples.rasters], np.int64)
        buffer = io.BytesIO()
        np.savez(
            buffer, rasters=np.frombuffer(b"".join(samples.rasters), np.uint8), raster_lengths=lengths,
            measurements=samples.measurements, path_offsets=samples.path_offsets, speed_profile=samples.speed_profile,
            weight=samples.weight, perturbed=samples.perturbed, perturbation=samples.perturbation,
            stop_m=samples.stop_m,
        )  # fmt: skip
        write_atomically(self.round_path(r), buffer.getvalue())

    def load_round(self, r: int) -> Samples | None:
        path = self.round_path(r)
        if not path.is_file():
            return None
        try:
            data = read_npz(path, ROUND_ARRAYS, MAX_ROUND_BYTES, optional=("stop_m",))
            count = len(data["weight"])
            # a round from before the stop point's label has none (NaN: not learned from)
            stops = data.get("stop_m", np.full(count, np.nan, np.float32))
            if stops.shape != (count,):
                raise ValueError(f"its stop points are {stops.shape}, for {count} samples")
            blob, lengths = data["rasters"].tobytes(), data["raster_lengths"]
            if lengths.ndim != 1 or (lengths < 0).any() or int(lengths.sum()) != len(blob):
                raise ValueError("its raster lengths do not add up to its rasters")
            ends = np.cumsum(lengths)
            rasters = [blob[e - n : e] for e, n in zip(ends.tolist(), lengths.tolist(), strict=True)]
            return Samples(rasters, data["measurements"], data["path_offsets"], data["speed_profile"],
                           data["weight"], data["perturbed"], data["perturbation"],
                           stops)  # fmt: skip
        except NPZ_ERRORS as exc:
            raise PribootError(
                f"round samples {path} cannot be read ({exc}); delete it to drive the round again"
            ) from None


def history_dict(history: History) -> dict[str, Any]:
    return asdict(history)
