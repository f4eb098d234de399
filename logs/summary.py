"""What a log holds, in numbers: for `priboot logs info`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logs.frame import ActorClass
from logs.mcap_log import LogMetadata, LogReader


@dataclass(frozen=True)
class LogSummary:
    path: Path
    metadata: LogMetadata
    frames: int
    duration_s: float
    distance_m: float  # ego path length
    mean_actors: float
    max_actors: int
    max_pedestrians: int
    size_bytes: int


def summarise_log(path: Path) -> LogSummary:
    with LogReader(path) as reader:
        xy, actors, peds = [], [], []
        for frame in reader:
            xy.append((frame.ego.x_m, frame.ego.y_m))
            actors.append(len(frame.actors))
            peds.append(int(np.count_nonzero(frame.actors.actor_class == ActorClass.PEDESTRIAN)))
        points = np.asarray(xy, float).reshape(-1, 2)
        distance = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0
        return LogSummary(
            path=path,
            metadata=reader.metadata,
            frames=reader.frame_count,
            duration_s=reader.duration_s,
            distance_m=distance,
            mean_actors=float(np.mean(actors)) if actors else 0.0,
            max_actors=max(actors, default=0),
            max_pedestrians=max(peds, default=0),
            size_bytes=path.stat().st_size,
        )
