"""What the expert is told besides its BEV, from a Frame and its route: the measurements.

measurements (MEASUREMENT_SIZE,) float32, laid out and scaled by `LAYOUT` (MeasurementLayout):
  0     speed / 10 m/s
  1     front-wheel angle / 0.6 rad            (the previous command's steering, as the car holds it)
  2     longitudinal acceleration / 3 m/s^2     (the previous command's throttle or brake)
  3-24  the route's centre line at ROUTE_DISTANCES_M (0, 1.5, ... 15 m) from the ego's progress,
        ego frame (x forward, y left) / 20 m: what the path is composed on (priboot.expert.path)
  25-26 route point FAR_TARGET_M ahead, ego frame / 40 m
  27-30 navigation command one-hot: follow lane, turn left, turn right, go straight (through the
        next junction, from COMMAND_RANGE_M before it until the route leaves it)
Whatever reads a quantity back (the policy reads the speed and the route points) decodes it
through `LAYOUT` too. LAYOUT_VERSION names the layout in checkpoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from logs.frame import MAX_SPEED_MPS, Frame
from priboot.expert.path import ROUTE_DISTANCES_M, route_points_ego
from priboot.map.geometry import to_ego_frame, to_world_frame  # noqa: F401 - re-exported: the expert's frames
from priboot.map.route_path import RoutePath

_Batch = TypeVar("_Batch")  # a numpy array or a torch tensor: both slice and scale alike

LAYOUT_VERSION = 2  # 1: route points at 10 and 25 m only (11 values), time-indexed waypoints
FAR_TARGET_M = 25.0
COMMAND_RANGE_M = 25.0
COMMANDS = ("follow", "left", "right", "straight")
_DIRECTION_COMMAND = {"l": 1, "L": 1, "t": 1, "r": 2, "R": 2, "s": 3}
JUNCTION_LENGTH_M = 25.0  # a command lasts this far past the junction entry at most
ROUTE_POINT_RANGE_M = 1000.0  # a route ends long before its points are this far (a 30 m deviation ends it)
_ROUTE_SLOTS = 2 * len(ROUTE_DISTANCES_M)


@dataclass(frozen=True)
class MeasurementLayout:
    """Where each quantity sits in the measurement vector and its scale: one object encodes and
    decodes, so a scale changes in one place."""

    speed_scale_mps: float = 10.0
    steer_scale_rad: float = 0.6
    accel_scale_mps2: float = 3.0
    route_scale_m: float = 20.0
    far_scale_m: float = 40.0
    route_start: int = 3
    far_start: int = 3 + _ROUTE_SLOTS
    command_start: int = 5 + _ROUTE_SLOTS
    size: int = 9 + _ROUTE_SLOTS

    def encode(self, speed_mps: float, steer_rad: float, accel_mps2: float, route_ego_m: np.ndarray,
               far_ego_m: np.ndarray, command: int) -> np.ndarray:  # fmt: skip
        out = np.zeros(self.size, np.float32)
        out[0] = speed_mps / self.speed_scale_mps
        out[1] = steer_rad / self.steer_scale_rad
        out[2] = accel_mps2 / self.accel_scale_mps2
        out[self.route_start : self.far_start] = np.asarray(route_ego_m).reshape(-1) / self.route_scale_m
        out[self.far_start : self.command_start] = far_ego_m / self.far_scale_m
        out[self.command_start + command] = 1.0
        return out

    def speed_mps(self, measurement: np.ndarray) -> float:
        return float(measurement[0]) * self.speed_scale_mps

    def steer_rad(self, measurement: np.ndarray) -> float:
        """The front wheels' angle a measurement vector carries."""
        return float(measurement[1]) * self.steer_scale_rad

    def speeds_mps(self, measurements: _Batch) -> _Batch:
        """(...,) the speeds of measurement vectors (..., size), numpy arrays or torch tensors."""
        return measurements[..., 0] * self.speed_scale_mps

    def route_points(self, measurement: np.ndarray) -> np.ndarray:
        """(..., len(ROUTE_DISTANCES_M), 2) the route's centre-line points (ego frame, m) of
        measurement vectors (..., size)."""
        m = np.asarray(measurement, np.float64)
        return m[..., self.route_start : self.far_start].reshape(*m.shape[:-1], -1, 2) * self.route_scale_m

    def range_problem(self, measurement: np.ndarray) -> str | None:
        """Why a measurement vector (from the wire, say) cannot come from a road vehicle, or None:
        |speed| <= MAX_SPEED_MPS, |front-wheel angle| <= pi/2 rad, |acceleration| <= 50 m/s^2,
        route points within ROUTE_POINT_RANGE_M of the ego, the command one-hot (protocol.md)."""
        m = np.asarray(measurement, np.float64)
        if m.shape != (self.size,) or not np.isfinite(m).all():
            return f"measurements must be {self.size} finite numbers"
        speed, steer, accel = m[0] * self.speed_scale_mps, m[1] * self.steer_scale_rad, m[2] * self.accel_scale_mps2
        if abs(speed) > MAX_SPEED_MPS or abs(steer) > math.pi / 2 or abs(accel) > 50.0:
            return (f"measurements: speed {speed:.3g} m/s, steer {steer:.3g} rad or acceleration {accel:.3g} "
                    f"m/s^2 is beyond any road vehicle's (|speed| <= {MAX_SPEED_MPS:g}, |steer| <= pi/2, "
                    "|accel| <= 50)")  # fmt: skip
        points = np.concatenate([self.route_points(m).reshape(-1), m[self.far_start : self.command_start]
                                 * self.far_scale_m])  # fmt: skip
        if np.abs(points).max() > ROUTE_POINT_RANGE_M:
            return f"measurements: a route point lies beyond {ROUTE_POINT_RANGE_M:g} m of the ego"
        command = m[self.command_start : self.size]
        if not (np.isin(command, (0.0, 1.0)).all() and command.sum() == 1.0):
            return (f"measurements: the navigation command's slots ({self.command_start}-{self.size - 1}) "
                    f"must be one-hot (one 1, the rest 0), got {command.tolist()}")  # fmt: skip
        return None


LAYOUT = MeasurementLayout()
MEASUREMENT_SIZE = LAYOUT.size


def straight_road_measurement(speed_mps: float, command: int = 0) -> np.ndarray:
    """The measurements of an ego on a straight route's centre line, wheels straight: a
    well-formed observation for examples, benchmarks and tests without a town."""
    route = np.stack([np.asarray(ROUTE_DISTANCES_M), np.zeros(len(ROUTE_DISTANCES_M))], axis=1)
    return LAYOUT.encode(speed_mps, 0.0, 0.0, route, np.array([FAR_TARGET_M, 0.0]), command)


def navigation_command(path: RoutePath, progress_m: float) -> int:
    """Index into COMMANDS for the ego `progress_m` along its route."""
    s = progress_m
    for entry_m, direction in path.turns_progress:
        if entry_m - COMMAND_RANGE_M <= s <= entry_m + JUNCTION_LENGTH_M:
            return _DIRECTION_COMMAND.get(direction, 0)
        if entry_m > s:
            break
    return 0


def measurements(
    frame: Frame, path: RoutePath, pose: tuple[float, float, float] | None = None, progress_m: float | None = None
) -> np.ndarray:
    """The measurement vector of a Frame, optionally as seen from another ego pose (a
    perturbed one) at another route progress."""
    ego = frame.ego
    x, y, yaw = pose if pose is not None else (ego.x_m, ego.y_m, ego.yaw_rad)
    s = frame.route.distance_along_m if progress_m is None else progress_m
    route = route_points_ego(path, s, x, y, yaw)
    far = to_ego_frame(path.point_along(s, FAR_TARGET_M), x, y, yaw)
    return LAYOUT.encode(ego.speed_mps, ego.steer_rad, ego.accel_mps2, route, far, navigation_command(path, s))
