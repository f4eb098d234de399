"""Training samples from logs: the BEV the ego saw, its measurements, and what it did next.

Targets, per sampled Frame:
- the path: lateral offsets from the route's centre line at PATH_DISTANCES_M (priboot.expert.path),
  labelled as the bootstrapping labeller labels them: the ego's offset faded out over RECOVERY_S
  at its speed. The logs' own lateral line is not the target (SUMO's centre strays up to half a
  metre either side of the lane centre in bends, path.py); the path teacher is one.
- the target speed: the logged speed TARGET_SPEED_AHEAD_S (1 s) later (the speed controller
  closes that gap in about a second, as the driver did): the logs' human style. Samples keep the
  logged speed at every SPEED_PROFILE_TIMES_S (0.5-2 s); the target is one of them, and a
  network with a speed-profile head learns them all (ModelConfig.speed_profile_points).

- the stop point (a stop-point head learns it, ModelConfig.stop_point): how far ahead the car
  next stands, where it was moving (over STOP_LABEL_MOVING_MPS) and stands within STOP_RANGE_M
  (NO_STOP_M where it drives on past that, NaN where the log ends first or the car stands now):
  where the driver stopped, so that a stop is a place the network can see coming, not a moment.

Off-distribution examples (ChauffeurNet-style): a share of the moving Frames also gets a copy
seen from a perturbed pose (lateral offset uniform in +-lateral_m, heading uniform in
+-heading_deg), the BEV re-rendered from there, its measurements from there, and the path label
of that pose (its own offset from the centre line, faded out); copies weigh perturbed_weight
in the loss.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from logs.atomic import file_sha256
from logs.frame import Frame
from logs.mcap_log import LogReader
from priboot.bev.config import BevConfig
from priboot.bev.render import BevDrive, BevRenderer
from priboot.expert.features import MEASUREMENT_SIZE, measurements
from priboot.expert.path import PATH_POINTS, recovery_offsets
from priboot.expert.train_args import SampleConfig  # re-exported: where samples are configured
from priboot.map.log_town import route_path_for_log, town_for_log
from priboot.map.route_path import RoutePath
from priboot.map.town import Town

TARGET_SPEED_AHEAD_S = 1.0
# The speeds a sample records ahead: the target speed and, for a network that learns it, the
# whole profile (the longitudinal supervision the time-indexed waypoints of layout v1 gave).
SPEED_PROFILE_TIMES_S = (0.5, 1.0, 1.5, 2.0)
TARGET_SPEED_INDEX = SPEED_PROFILE_TIMES_S.index(TARGET_SPEED_AHEAD_S)
# The stop point's label (as the labeller's, priboot.expert.labels.stop_point_m): the distance
# to where the car next stands (below STANDING_MPS), within STOP_RANGE_M of it; standing
# samples have none (NaN): when to go again is the target speed's business.
STOP_RANGE_M = 30.0
NO_STOP_M = -1.0
STANDING_MPS = 0.1
# The stop point is learned, and caps the speed, down to this speed: a stop sign is kept only
# by standing (below STANDING_MPS at the line), so the cap must hold until the car stands, and
# the car moving off again must be taught that the place is passed (not a stop again).
STOP_LABEL_MOVING_MPS = 0.1


@dataclass
class Samples:
    """Samples as arrays (N rows); rasters zlib-compressed, one bytes object each."""

    rasters: list[bytes]
    measurements: np.ndarray  # (N, MEASUREMENT_SIZE) float32
    path_offsets: np.ndarray  # (N, PATH_POINTS) float32: lateral offsets from the centre line, m (+ left)
    speed_profile: np.ndarray  # (N, len(SPEED_PROFILE_TIMES_S)) float32: speed m/s at those times ahead
    weight: np.ndarray  # (N,) float32
    perturbed: np.ndarray  # (N,) bool
    perturbation: np.ndarray  # (N, 2) float32: lateral offset m (+ left), heading offset rad; 0 if not perturbed
    stop_m: np.ndarray  # (N,) float32: the stop point m ahead, NO_STOP_M, or NaN (no label)

    def __len__(self) -> int:
        return len(self.rasters)

    @property
    def target_speed(self) -> np.ndarray:
        """(N,) the speed TARGET_SPEED_AHEAD_S ahead: what the speed head learns."""
        return self.speed_profile[:, TARGET_SPEED_INDEX]

    @staticmethod
    def empty(measurement_size: int) -> Samples:
        return Samples([], np.zeros((0, measurement_size), np.float32), np.zeros((0, PATH_POINTS), np.float32),
                       np.zeros((0, len(SPEED_PROFILE_TIMES_S)), np.float32), np.zeros(0, np.float32),
                       np.zeros(0, bool), np.zeros((0, 2), np.float32), np.zeros(0, np.float32))  # fmt: skip

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        return Samples(
            [r for p in parts for r in p.rasters],
            np.concatenate([p.measurements for p in parts]),
            np.concatenate([p.path_offsets for p in parts]),
            np.concatenate([p.speed_profile for p in parts]),
            np.concatenate([p.weight for p in parts]),
            np.concatenate([p.perturbed for p in parts]),
            np.concatenate([p.perturbation for p in parts]),
            np.concatenate([p.stop_m for p in parts]),
        )


def compress_raster(raster: np.ndarray) -> bytes:
    return zlib.compress(np.ascontiguousarray(raster, np.uint8).tobytes(), 1)


def decompress_raster(data: bytes, config: BevConfig) -> np.ndarray:
    h, w = config.size_px
    return np.frombuffer(zlib.decompress(data), np.uint8).reshape(len(config.channels), h, w)


def _speed_profile(frames: list[Frame], i: int, steps: list[int], target_step: int) -> list[float] | None:
    """The logged speeds `steps` after frame i; None without a frame `target_step` after it (the
    target speed's). Times past the log's end take its last speed: the route ended there."""
    if i + target_step >= len(frames):
        return None
    return [frames[min(i + k, len(frames) - 1)].ego.speed_mps for k in steps]


def hindsight_stop_m(frames: list[Frame], i: int) -> float:
    """How far ahead the driver of a log next stood after frame i (the stop point's label):
    NaN where it stands at i or the log ends before it stood or drove STOP_RANGE_M on."""
    if frames[i].ego.speed_mps <= STOP_LABEL_MOVING_MPS:
        return math.nan
    start = frames[i].route.distance_along_m
    for later in frames[i + 1 :]:
        travelled = later.route.distance_along_m - start
        if travelled > STOP_RANGE_M:
            return NO_STOP_M
        if later.ego.speed_mps < STANDING_MPS:
            return max(0.0, travelled)
    return math.nan


def samples_from_frames(
    frames: list[Frame], drive: BevDrive, route: RoutePath, config: SampleConfig, rng: np.random.Generator,
    step_length_s: float,
) -> Samples:  # fmt: skip
    """Samples of one drive, its frames fed in order to `drive` (a fresh one: history channels)."""
    speed_steps = [int(round(t / step_length_s)) for t in SPEED_PROFILE_TIMES_S]
    rasters, meas, offsets, speeds, weights, perturbed, perturbation, stops = [], [], [], [], [], [], [], []
    for i, frame in enumerate(frames):
        raster = drive.push(frame)  # every frame, so history channels are right
        if i % config.every:
            continue
        profile = _speed_profile(frames, i, speed_steps, speed_steps[TARGET_SPEED_INDEX])
        if profile is None:
            continue
        ego = frame.ego
        stop_m = hindsight_stop_m(frames, i)
        rasters.append(compress_raster(raster))
        meas.append(measurements(frame, route))
        offsets.append(recovery_offsets(frame.route.lateral_offset_m, ego.speed_mps))
        speeds.append(profile)
        weights.append(1.0)
        perturbed.append(False)
        perturbation.append((0.0, 0.0))
        stops.append(stop_m)
        if ego.speed_mps < config.min_speed_to_perturb_mps or rng.random() >= config.perturb_fraction:
            continue
        offset = float(rng.uniform(-config.lateral_m, config.lateral_m))
        dyaw = math.radians(float(rng.uniform(-config.heading_deg, config.heading_deg)))
        yaw = ego.yaw_rad
        pose = (ego.x_m - offset * math.sin(yaw), ego.y_m + offset * math.cos(yaw), yaw + dyaw)
        progress, lateral_m = route.project(np.array(pose[:2]), frame.route.distance_along_m)
        rasters.append(compress_raster(drive.render(frame, pose=pose)))
        meas.append(measurements(frame, route, pose=pose, progress_m=progress))
        offsets.append(recovery_offsets(lateral_m, ego.speed_mps))
        speeds.append(profile)
        weights.append(config.perturbed_weight)
        perturbed.append(True)
        perturbation.append((offset, dyaw))
        stops.append(stop_m)  # its progress is within a metre of the frame's
    if not rasters:
        return Samples.empty(MEASUREMENT_SIZE)
    return Samples(rasters, np.array(meas, np.float32), np.array(offsets, np.float32),
                   np.array(speeds, np.float32).reshape(-1, len(SPEED_PROFILE_TIMES_S)),
                   np.array(weights, np.float32), np.array(perturbed, bool),
                   np.array(perturbation, np.float32).reshape(-1, 2), np.array(stops, np.float32))  # fmt: skip


def log_hash(path: Path) -> str:
    return file_sha256(path)


def samples_from_log(path: Path, bev: BevConfig, config: SampleConfig, towns: dict[str, Town] | None = None) -> Samples:
    with LogReader(path) as reader:
        town = town_for_log(reader.metadata, path, towns)
        route = route_path_for_log(town, reader.metadata, path)
        frames = list(reader.frames())
        step_length_s = reader.metadata.step_length_s
    drive = BevRenderer(town, bev).start_drive(route)
    rng = np.random.default_rng([config.seed, int(log_hash(path)[:8], 16)])
    return samples_from_frames(frames, drive, route, config, rng, step_length_s)
