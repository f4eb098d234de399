"""Training samples from logs: the BEV the ego saw, its measurements, and what it did next.

Targets, per sampled Frame: WAYPOINT_TIMES_S (0.5, 1.0, 1.5, 2.0 s ahead) of the logged ego
centre in the ego frame, and the target speed: the logged speed TARGET_SPEED_AHEAD_S (1 s)
later (the speed controller closes that gap in about a second, as the driver did).

Off-distribution examples (ChauffeurNet-style): a share of the moving Frames also gets a copy
seen from a perturbed pose (lateral offset uniform in +-lateral_m, heading uniform in
+-heading_deg), the BEV re-rendered from there, and waypoints on a recovery path that leaves
the perturbed pose and rejoins the logged trajectory by `recovery_s`: the logged future points
shifted sideways by the perturbation's offset times (1 - smoothstep(t / recovery_s)). A copy
whose path would need more curvature than the car can steer (or than max_curvature_per_m) is
dropped; copies weigh perturbed_weight in the loss.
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
from priboot.expert.features import MEASUREMENT_SIZE, measurements, to_ego_frame
from priboot.expert.train_args import SampleConfig  # re-exported: where samples are configured
from priboot.map.log_town import route_path_for_log, town_for_log
from priboot.map.route_path import RoutePath
from priboot.map.town import Town

WAYPOINT_TIMES_S = (0.5, 1.0, 1.5, 2.0)
TARGET_SPEED_AHEAD_S = 1.0


@dataclass
class Samples:
    """Samples as arrays (N rows); rasters zlib-compressed, one bytes object each."""

    rasters: list[bytes]
    measurements: np.ndarray  # (N, MEASUREMENT_SIZE) float32
    waypoints: np.ndarray  # (N, len(WAYPOINT_TIMES_S), 2) float32, ego frame
    target_speed: np.ndarray  # (N,) float32
    weight: np.ndarray  # (N,) float32
    perturbed: np.ndarray  # (N,) bool
    perturbation: np.ndarray  # (N, 2) float32: lateral offset m (+ left), heading offset rad; 0 if not perturbed

    def __len__(self) -> int:
        return len(self.rasters)

    @staticmethod
    def empty(measurement_size: int) -> Samples:
        k = len(WAYPOINT_TIMES_S)
        return Samples([], np.zeros((0, measurement_size), np.float32), np.zeros((0, k, 2), np.float32),
                       np.zeros(0, np.float32), np.zeros(0, np.float32), np.zeros(0, bool),
                       np.zeros((0, 2), np.float32))  # fmt: skip

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        return Samples(
            [r for p in parts for r in p.rasters],
            np.concatenate([p.measurements for p in parts]),
            np.concatenate([p.waypoints for p in parts]),
            np.concatenate([p.target_speed for p in parts]),
            np.concatenate([p.weight for p in parts]),
            np.concatenate([p.perturbed for p in parts]),
            np.concatenate([p.perturbation for p in parts]),
        )


def compress_raster(raster: np.ndarray) -> bytes:
    return zlib.compress(np.ascontiguousarray(raster, np.uint8).tobytes(), 1)


def decompress_raster(data: bytes, config: BevConfig) -> np.ndarray:
    h, w = config.size_px
    return np.frombuffer(zlib.decompress(data), np.uint8).reshape(len(config.channels), h, w)


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def path_curvatures(points_ego: np.ndarray) -> np.ndarray:
    """Curvature (1/m) of the path from the ego (origin, heading +x) through the points:
    at the start (the circle tangent to +x through the first point) and at each interior point
    (the circle through three consecutive points). Points closer than 0.5 m together are merged."""
    pts = [np.zeros(2)]
    for p in points_ego:
        if np.linalg.norm(p - pts[-1]) >= 0.5:
            pts.append(np.asarray(p, float))
    pts = np.array(pts)
    if len(pts) < 2:
        return np.zeros(0)
    first = pts[1]
    curv = [2.0 * first[1] / max(1e-9, float(first @ first))]
    for a, b, c in zip(pts[:-2], pts[1:-1], pts[2:], strict=True):
        area2 = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        denom = np.linalg.norm(b - a) * np.linalg.norm(c - b) * np.linalg.norm(c - a)
        curv.append(2.0 * area2 / max(denom, 1e-9))
    return np.abs(np.array(curv))


def recovery_waypoints(logged_world: np.ndarray, normals: np.ndarray, offset_m: float, recovery_s: float) -> np.ndarray:
    """The logged future points (K, 2) shifted along their left normals (K, 2) by the offset,
    fading out by recovery_s."""
    fade = 1.0 - smoothstep(np.array(WAYPOINT_TIMES_S) / recovery_s)
    return logged_world + normals * (offset_m * fade)[:, None]


def _future(frames: list[Frame], i: int, steps: list[int]) -> list[Frame] | None:
    if i + max(steps) >= len(frames):
        return None
    return [frames[i + k] for k in steps]


def samples_from_frames(
    frames: list[Frame], drive: BevDrive, route: RoutePath, config: SampleConfig, rng: np.random.Generator,
    step_length_s: float,
) -> Samples:  # fmt: skip
    """Samples of one drive, its frames fed in order to `drive` (a fresh one: history channels)."""
    steps = [int(round(t / step_length_s)) for t in WAYPOINT_TIMES_S]
    speed_step = int(round(TARGET_SPEED_AHEAD_S / step_length_s))
    rasters, meas, wps, speeds, weights, perturbed, perturbation = [], [], [], [], [], [], []
    max_curv = config.max_curvature_per_m
    for i, frame in enumerate(frames):
        raster = drive.push(frame)  # every frame, so history channels are right
        if i % config.every:
            continue
        future = _future(frames, i, [*steps, speed_step])
        if future is None:
            continue
        ego = frame.ego
        logged = np.array([[f.ego.x_m, f.ego.y_m] for f in future[: len(steps)]])
        target_speed = future[-1].ego.speed_mps
        waypoints = to_ego_frame(logged, ego.x_m, ego.y_m, ego.yaw_rad)
        rasters.append(compress_raster(raster))
        meas.append(measurements(frame, route))
        wps.append(waypoints)
        speeds.append(target_speed)
        weights.append(1.0)
        perturbed.append(False)
        perturbation.append((0.0, 0.0))
        if ego.speed_mps < config.min_speed_to_perturb_mps or rng.random() >= config.perturb_fraction:
            continue
        offset = float(rng.uniform(-config.lateral_m, config.lateral_m))
        dyaw = math.radians(float(rng.uniform(-config.heading_deg, config.heading_deg)))
        yaw = ego.yaw_rad
        pose = (ego.x_m - offset * math.sin(yaw), ego.y_m + offset * math.cos(yaw), yaw + dyaw)
        headings = np.array([f.ego.yaw_rad for f in future[: len(steps)]])
        normals = np.stack([-np.sin(headings), np.cos(headings)], axis=1)
        recovered = to_ego_frame(recovery_waypoints(logged, normals, offset, config.recovery_s), *pose)
        if path_curvatures(recovered).max(initial=0.0) > max_curv:
            continue
        progress, _ = route.project(np.array(pose[:2]), frame.route.distance_along_m)
        rasters.append(compress_raster(drive.render(frame, pose=pose)))
        meas.append(measurements(frame, route, pose=pose, progress_m=progress))
        wps.append(recovered)
        speeds.append(target_speed)
        weights.append(config.perturbed_weight)
        perturbed.append(True)
        perturbation.append((offset, dyaw))
    if not rasters:
        return Samples.empty(MEASUREMENT_SIZE)
    return Samples(rasters, np.array(meas, np.float32), np.array(wps, np.float32), np.array(speeds, np.float32),
                   np.array(weights, np.float32), np.array(perturbed, bool),
                   np.array(perturbation, np.float32).reshape(-1, 2))  # fmt: skip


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
