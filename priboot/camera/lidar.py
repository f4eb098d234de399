"""A LiDAR-like range scan: beams in the ground plane from the ego's centre, each reporting the
distance to the first actor box or kerb (the drivable area's edge) it meets, or its reach."""

from __future__ import annotations

import numpy as np

from logs.frame import Frame
from priboot.camera.config import CameraConfig
from priboot.map.town import Town


class RangeScanner:
    def __init__(self, town: Town, config: CameraConfig | None = None) -> None:
        self.town, self.config = town, config or CameraConfig()
        c = self.config
        self._angles = 2.0 * np.pi * np.arange(c.lidar_beams) / c.lidar_beams  # from straight ahead, anticlockwise
        self._steps = np.arange(c.lidar_step_m, c.lidar_range_m + 1e-9, c.lidar_step_m)

    def scan(self, frame: Frame) -> np.ndarray:
        """(beams,) float32 ranges in metres; a beam that meets nothing reads lidar_range_m. The
        kerb is where a beam first leaves the drivable area (from a point off it: at once)."""
        ego, reach = frame.ego, self.config.lidar_range_m
        heading = ego.yaw_rad + self._angles
        d = np.stack([np.cos(heading), np.sin(heading)], axis=1)  # (B, 2)
        origin = np.array([ego.x_m, ego.y_m])
        points = origin + d[:, None, :] * self._steps[None, :, None]  # (B, S, 2)
        off_road = ~self.town.drivable_area.contains(points)
        first = np.where(off_road.any(axis=1), off_road.argmax(axis=1), -1)
        ranges = np.where(first >= 0, self._steps[np.maximum(first, 0)], reach)
        actors = frame.actors
        if len(actors):
            ranges = np.minimum(ranges, self._box_ranges(origin, d, actors.pose, actors.extent_m, reach))
        return ranges.astype(np.float32)

    @staticmethod
    def _box_ranges(origin: np.ndarray, d: np.ndarray, pose: np.ndarray, extent_m: np.ndarray,
                    reach: float) -> np.ndarray:  # fmt: skip
        """(B,) the nearest entry of each beam into any box (slabs in each box's frame)."""
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])  # (N,)
        rel = origin[None, :] - pose[:, :2]  # (N, 2)
        o = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)  # (N, 2)
        dl = np.stack([c[None] * d[:, :1] + s[None] * d[:, 1:], -s[None] * d[:, :1] + c[None] * d[:, 1:]], axis=-1)
        half = 0.5 * extent_m[None]  # (1, N, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o[None]) / dl, (half - o[None]) / dl  # (B, N, 2)
        t_in = np.nanmax(np.minimum(t1, t2), axis=2)
        t_out = np.nanmin(np.maximum(t1, t2), axis=2)
        hit = (t_in <= t_out) & (t_out > 0)
        return np.where(hit, np.maximum(t_in, 0.0), reach).min(axis=1)
