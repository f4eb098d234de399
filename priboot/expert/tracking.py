"""Steering that tracks a path through the car's own steering: a short rollout controller (MPC
over the path, on the bicycle model the world drives the ego with).

Pure pursuit steers for the arc to one point ahead, so it turns in before a bend and cuts it,
and it ignores how fast the wheels can turn (VehicleParams.max_steer_rate_radps, about 1 rad/s):
at a junction turn's speed the wheels are still turning in when the car is already in the bend,
and the car runs wide on the way out. The rollout controller instead tries a set of steering
commands, each held for a first phase and then changed to a second, drives each on the same
kinematic bicycle with the same rate limit for the horizon (1 s, or 8 m at low speed), and takes
the first command of the plan whose centre stays closest to the path (its distance from the
nearest segment) with its heading along it. Replanned every step, as MPC is.

Below TrackingConfig.min_speed_mps the car covers too little ground for the rate limit to
matter, and pure pursuit steers.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from logs.errors import PribootError
from priboot.sim.vehicle import VehicleParams


@dataclass(frozen=True)
class TrackingConfig:
    """The rollout's shape. A plan is FIRST steer held for `switch_steps` steps, then SECOND for
    the rest, each a fraction of the car's maximum steer. A longer horizon fits its two phases to
    more of the bend and turns in early (benchmarks/tracking.py: at 2 s the centre strays 0.9 m in
    an S of 8 m radii, at 1 s 0.25 m, pure pursuit 0.33 m)."""

    steps: int = 12
    switch_steps: int = 3
    first_steers: int = 13
    second_steers: int = 5
    refine_steers: int = 7  # each refinement: this many first steers by 3 second steers about the best
    refinements: int = 2
    horizon_s: float = 1.0
    min_horizon_m: float = 8.0  # at low speed the horizon stretches to cover this much road
    max_horizon_s: float = 3.0
    heading_weight_m2: float = 4.0  # a heading error of 0.5 rad costs as much as 1 m off the path
    min_speed_mps: float = 1.0

    def __post_init__(self) -> None:
        if not 1 <= self.switch_steps <= self.steps:
            raise PribootError(f"tracking switch_steps must lie in [1, steps={self.steps}], got {self.switch_steps}")
        if self.first_steers < 3 or self.second_steers < 1:
            raise PribootError("tracking needs >= 3 first steers and >= 1 second steer")
        if not 0 < self.horizon_s <= 5.0:
            raise PribootError(f"tracking horizon_s must lie in (0, 5], got {self.horizon_s}")


DEFAULT_TRACKING = TrackingConfig()


def _plans(first: np.ndarray, second: np.ndarray, config: TrackingConfig) -> np.ndarray:
    """(N, steps) commanded steer fractions: every first steer, then every second steer."""
    first = np.minimum(np.maximum(first, -1.0), 1.0)
    second = np.minimum(np.maximum(second, -1.0), 1.0)
    plans = np.empty((len(first) * len(second), config.steps))
    plans[:, : config.switch_steps] = np.repeat(first, len(second))[:, None]
    plans[:, config.switch_steps :] = np.tile(second, len(first))[:, None]
    return plans


@functools.cache
def _grids(config: TrackingConfig) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """The coarse first and second steers, and each refinement's offsets about the best plan."""
    spacing = 2.0 / (config.first_steers - 1)
    offsets = []
    for _ in range(config.refinements):
        offsets.append((np.linspace(-spacing, spacing, config.refine_steers), np.array([-spacing, 0.0, spacing])))
        spacing *= 2.0 / (config.refine_steers - 1)
    coarse = np.linspace(-1.0, 1.0, config.first_steers), np.linspace(-1.0, 1.0, config.second_steers)
    return coarse[0], coarse[1], tuple(offsets)


def path_segments(path_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The path as segments from the ego's centre (the ego frame's origin: the labels and the
    network's offsets begin from the ego's own lateral offset) through its points, its last one
    continued straight on by EXTEND_M: their starts (M, 2), unit directions (M, 2), lengths (M,)
    and headings (M,)."""
    p = np.vstack([np.zeros((1, 2)), np.asarray(path_m, np.float64)])
    seg = np.diff(p, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    keep = length > 1e-6
    starts, seg, length = p[:-1][keep], seg[keep], length[keep]
    unit = seg / length[:, None]
    length = length.copy()
    length[-1] += EXTEND_M
    return starts, unit, length, np.arctan2(unit[:, 1], unit[:, 0])


EXTEND_M = 10.0
TIE_BREAK_M2_PER_RAD2 = 1e-6


def steer_by_rollout(
    path_m: np.ndarray,
    speed_mps: float,
    steer_rad: float,
    vehicle: VehicleParams,
    config: TrackingConfig | None = None,
) -> float | None:
    """Steer in [-1, 1] for an ego-frame path (K, 2) from the ego's centre, the car at
    `speed_mps` with its front wheels at `steer_rad`; None where the rollout does not apply (too
    slow, or a path of fewer than 2 distinct points): the caller steers by pure pursuit."""
    config = config or DEFAULT_TRACKING
    speed = abs(float(speed_mps))
    path = np.asarray(path_m, np.float64)
    if speed < config.min_speed_mps or len(path) < 2 or not np.isfinite(path).all():
        return None
    lengths = np.hypot(*np.diff(path, axis=0).T)
    if float(lengths.max()) < 1e-6:
        return None
    horizon_s = min(config.max_horizon_s, max(config.horizon_s, config.min_horizon_m / speed))
    dt = horizon_s / config.steps
    step_m = speed * dt
    segments = path_segments(path)
    steer0 = float(np.clip(steer_rad, -vehicle.max_steer_rad, vehicle.max_steer_rad))

    def best(first: np.ndarray, second: np.ndarray) -> tuple[float, float]:
        plans = _plans(first, second, config)
        cost = _rollout_cost(plans * vehicle.max_steer_rad, steer0, step_m, dt, segments, vehicle, config)
        i = int(np.argmin(cost))
        return float(plans[i, 0]), float(plans[i, -1])

    # coarse over the whole range, then finer and finer around the best plan
    coarse_first, coarse_second, refinements = _grids(config)
    first, second = best(coarse_first, coarse_second)
    for around_first, around_second in refinements:
        first, second = best(first + around_first, second + around_second)
    return first


def _steer_angles(targets: np.ndarray, steer0: float, max_delta: float, config: TrackingConfig) -> np.ndarray:
    """(N, steps + 1) the front wheels' angle at each step's start and the last one's end: each
    phase's target approached at the steering's rate limit, in closed form."""
    k = np.arange(config.switch_steps + 1)
    first = steer0 + np.minimum(np.maximum(targets[:, :1] - steer0, -k * max_delta), k * max_delta)
    k2 = np.arange(1, config.steps - config.switch_steps + 1)
    at_switch = first[:, -1:]
    second = at_switch + np.minimum(np.maximum(targets[:, -1:] - at_switch, -k2 * max_delta), k2 * max_delta)
    return np.concatenate([first, second], axis=1)


def _rollout_cost(
    targets: np.ndarray, steer0: float, step_m: float, dt: float,
    segments: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], vehicle: VehicleParams, config: TrackingConfig,
) -> np.ndarray:  # fmt: skip
    """(N,) each plan's cost: its centre's squared distance from the path, and its heading's
    from the nearest segment's, summed over the horizon. targets: (N, steps) front-wheel angles.
    The same kinematic bicycle as the world's (step_bicycle), at a constant speed."""
    angles = _steer_angles(targets, steer0, vehicle.max_steer_rate_radps * dt, config)
    curvature = np.tan(0.5 * (angles[:, :-1] + angles[:, 1:])) / vehicle.wheelbase_m
    yaw = np.cumsum(step_m * curvature, axis=1)
    mid_yaw = yaw - 0.5 * step_m * curvature
    ahead = vehicle.centre_ahead_of_rear_axle_m
    x = -ahead + np.cumsum(step_m * np.cos(mid_yaw), axis=1) + ahead * np.cos(yaw)
    y = np.cumsum(step_m * np.sin(mid_yaw), axis=1) + ahead * np.sin(yaw)
    starts, unit, length, heading = segments
    dx, dy = x[..., None] - starts[:, 0], y[..., None] - starts[:, 1]  # (N, steps, M)
    along = np.minimum(np.maximum(dx * unit[:, 0] + dy * unit[:, 1], 0.0), length)
    off2 = (dx - along * unit[:, 0]) ** 2 + (dy - along * unit[:, 1]) ** 2
    nearest = np.argmin(off2, axis=-1)
    heading_error = np.remainder(yaw - heading[nearest] + math.pi, 2 * math.pi) - math.pi
    cost = off2.min(axis=-1) + config.heading_weight_m2 * heading_error**2
    # Plans that the rate limit makes the same (a first command beyond what the wheels reach in
    # the first phase) tie: the smallest change of command wins.
    return cost.sum(axis=1) + TIE_BREAK_M2_PER_RAD2 * (targets[:, 0] - steer0) ** 2
