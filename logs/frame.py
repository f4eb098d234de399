"""The Frame: the world at one instant, as plain typed arrays with no SUMO handle inside.

Conventions (all rooms share them):
- world frame: SUMO network coordinates, x east, y north, metres;
- yaw: radians, counter-clockwise from +x, wrapped to (-pi, pi];
- poses are of the actor's **centre** (SUMO's front-bumper positions are converted once,
  in the world module);
- ego-frame quantities follow ROS REP-103: x forward, y left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum

import numpy as np


class ActorClass(IntEnum):
    CAR = 0
    TRUCK = 1
    BUS = 2
    BICYCLE = 3
    MOTORCYCLE = 4
    EMERGENCY = 5
    PEDESTRIAN = 6
    STATIC = 7  # a static obstacle a scenario places (a traffic cone): the leaderboard's static props


ACTOR_CLASS_NAMES: tuple[str, ...] = tuple(c.name.lower() for c in ActorClass)
# The Frames hold footprints; what draws them in 3D (rosbag and Foxglove markers, the camera)
# gives each class this height (m)
ACTOR_HEIGHT_M: dict[ActorClass, float] = {
    ActorClass.CAR: 1.5, ActorClass.TRUCK: 3.2, ActorClass.BUS: 3.0, ActorClass.BICYCLE: 1.7,
    ActorClass.MOTORCYCLE: 1.5, ActorClass.EMERGENCY: 2.4, ActorClass.PEDESTRIAN: 1.8, ActorClass.STATIC: 0.7,
}  # fmt: skip
EGO_HEIGHT_M = 1.5


class SignalState(IntEnum):
    """State of one traffic-light link, from SUMO's red/yellow/green characters."""

    UNKNOWN = 0  # not observed (e.g. imported FCD carries no signal states)
    RED = 1  # 'r'
    RED_YELLOW = 2  # 'u'
    YELLOW = 3  # 'y'
    GREEN_PRIORITY = 4  # 'G'
    GREEN_YIELD = 5  # 'g': green, but yield to foes
    GREEN_STOP = 6  # 's': green right-turn arrow, stop first
    OFF_BLINKING = 7  # 'o'
    OFF = 8  # 'O'


_SUMO_SIGNAL_CHARS = {
    "r": SignalState.RED,
    "u": SignalState.RED_YELLOW,
    "y": SignalState.YELLOW,
    "G": SignalState.GREEN_PRIORITY,
    "g": SignalState.GREEN_YIELD,
    "s": SignalState.GREEN_STOP,
    "o": SignalState.OFF_BLINKING,
    "O": SignalState.OFF,
}


def signal_state_from_sumo(char: str) -> SignalState:
    """Map one character of `trafficlight.getRedYellowGreenState` to a SignalState."""
    return _SUMO_SIGNAL_CHARS.get(char, SignalState.UNKNOWN)


def _arrays_equal(a: object, b: object) -> bool:
    for f in fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y)):
                return False
        elif x != y:
            return False
    return True


@dataclass(frozen=True, eq=False)
class EgoState:
    """The ego vehicle at one instant (pose of its centre)."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float  # signed along the heading (negative when reversing)
    accel_mps2: float  # longitudinal
    yaw_rate_radps: float
    steer_rad: float  # front-wheel angle, positive = left
    length_m: float
    width_m: float

    def __eq__(self, other: object) -> bool:
        return isinstance(other, EgoState) and _arrays_equal(self, other)

    @property
    def velocity_mps(self) -> np.ndarray:
        """World-frame velocity (2,) of the centre."""
        return self.speed_mps * np.array([np.cos(self.yaw_rad), np.sin(self.yaw_rad)])


@dataclass(frozen=True, eq=False)
class Actors:
    """Every actor within the frame's radius of the ego, as arrays of length N.

    ids: (N,) str; actor_class: (N,) uint8 ActorClass; pose: (N, 3) float64 centre x_m, y_m,
    yaw_rad; velocity_mps: (N, 2) world frame; extent_m: (N, 2) length, width;
    blue_light: (N,) bool, True for an emergency vehicle with its blue light on.
    """

    ids: np.ndarray
    actor_class: np.ndarray
    pose: np.ndarray
    velocity_mps: np.ndarray
    extent_m: np.ndarray
    blue_light: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Actors) and _arrays_equal(self, other)

    @staticmethod
    def empty() -> Actors:
        return Actors(
            ids=np.zeros(0, dtype=str),
            actor_class=np.zeros(0, np.uint8),
            pose=np.zeros((0, 3)),
            velocity_mps=np.zeros((0, 2)),
            extent_m=np.zeros((0, 2)),
            blue_light=np.zeros(0, bool),
        )


@dataclass(frozen=True, eq=False)
class SignalLinks:
    """Traffic-light links within the frame's radius, as arrays of length M.

    tls_ids: (M,) str, the SUMO traffic-light id; link_index: (M,) int32, SUMO's link index
    within that light (with the Town this gives the stop line and the movement);
    state: (M,) uint8 SignalState.
    """

    tls_ids: np.ndarray
    link_index: np.ndarray
    state: np.ndarray

    def __len__(self) -> int:
        return len(self.tls_ids)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SignalLinks) and _arrays_equal(self, other)

    @staticmethod
    def empty() -> SignalLinks:
        return SignalLinks(np.zeros(0, dtype=str), np.zeros(0, np.int32), np.zeros(0, np.uint8))


@dataclass(frozen=True, eq=False)
class RouteProgress:
    """Where the ego is along its route's centre line."""

    distance_along_m: float  # arc length of the ego's projection onto the route centre line
    route_length_m: float
    lateral_offset_m: float  # signed distance to the centre line, positive = left of it

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RouteProgress) and _arrays_equal(self, other)

    @property
    def fraction(self) -> float:
        return 0.0 if self.route_length_m <= 0 else min(1.0, self.distance_along_m / self.route_length_m)


@dataclass(frozen=True, eq=False)
class Frame:
    """The world at one instant of a drive."""

    step: int
    time_s: float
    ego: EgoState
    actors: Actors
    signals: SignalLinks
    route: RouteProgress

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Frame) and _arrays_equal(self, other)


SCENARIO_ACTOR_PREFIX = "scenario"  # a scenario's actors are `scenario<index>-<role>` in Frames: the scorer sees them
MAX_COORDINATE_M = 1e7  # 10,000 km: any real network lies within it
MAX_EXTENT_M = 30.0  # the longest road vehicle (an articulated bus or a long truck)
MAX_SPEED_MPS = 100.0
MAX_YAW_RAD = 4 * math.pi  # headings are wrapped to (-pi, pi]; SUMO's angles converted give at most 3 pi / 2


def frame_problem(frame: Frame) -> str | None:
    """What makes a Frame physically impossible (a Frame from the wire or a file, where nothing
    vouches for it), or None: non-finite or far-off poses, speeds and accelerations beyond any
    road vehicle's, extents that are not positive or longer than any vehicle, a negative route."""
    ego = frame.ego
    values = [ego.x_m, ego.y_m, ego.yaw_rad, ego.speed_mps, ego.accel_mps2, ego.yaw_rate_radps, ego.steer_rad]
    if not all(math.isfinite(v) for v in values) or max(abs(ego.x_m), abs(ego.y_m)) > MAX_COORDINATE_M:
        return "the ego's pose, speed, acceleration, yaw rate and steer must be finite, within 10,000 km of the origin"
    if abs(ego.yaw_rad) > MAX_YAW_RAD or abs(ego.yaw_rate_radps) > 100.0:
        return (f"the ego's yaw {ego.yaw_rad:g} rad or yaw rate {ego.yaw_rate_radps:g} rad/s is not a heading "
                "(|yaw| <= 4 pi, |yaw rate| <= 100 rad/s)")  # fmt: skip
    if abs(ego.speed_mps) > MAX_SPEED_MPS or abs(ego.accel_mps2) > 50.0 or abs(ego.steer_rad) > math.pi / 2:
        return (f"the ego's speed {ego.speed_mps:g} m/s, acceleration {ego.accel_mps2:g} m/s^2 or steer "
                f"{ego.steer_rad:g} rad is beyond any road vehicle's")  # fmt: skip
    if not (0.0 < ego.length_m <= MAX_EXTENT_M and 0.0 < ego.width_m <= MAX_EXTENT_M):
        return f"the ego's length {ego.length_m:g} m and width {ego.width_m:g} m must be within (0, {MAX_EXTENT_M:g}]"
    actors = frame.actors
    if len(actors):
        if not (np.isfinite(actors.pose).all() and np.isfinite(actors.velocity_mps).all()):
            return "every actor's pose and velocity must be finite"
        if np.abs(actors.pose[:, :2]).max() > MAX_COORDINATE_M or np.abs(actors.velocity_mps).max() > MAX_SPEED_MPS:
            return "an actor lies beyond 10,000 km of the origin or moves faster than any road user"
        if np.abs(actors.pose[:, 2]).max() > MAX_YAW_RAD:
            return "an actor's yaw is not a heading (|yaw| <= 4 pi)"
        if not ((actors.extent_m > 0.0) & (actors.extent_m <= MAX_EXTENT_M)).all():
            return f"every actor's length and width must be within (0, {MAX_EXTENT_M:g}] m"
    route = frame.route
    if not (math.isfinite(route.distance_along_m) and math.isfinite(route.route_length_m)
            and math.isfinite(route.lateral_offset_m)) or route.route_length_m < 0:  # fmt: skip
        return "the route progress must be finite and the route length >= 0"
    return None
