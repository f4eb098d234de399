"""The ego's kinematic bicycle model.

State is the rear-axle-referenced bicycle; the Frame reports the vehicle centre. Over one
step the speed and steer change linearly within their limits and the pose follows the exact
arc for the step's mean speed and steer, so a constant steer at constant speed traces the
closed-form circle of radius wheelbase / tan(steer) exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from logs.errors import PribootError


class EgoDriver(Enum):
    """Who moves the ego: SUMO's own driver model, or commands from outside (the bicycle model
    placed into SUMO). Here rather than in the world so that agents and the expert can name it
    without importing the simulator."""

    SUMO = "sumo"
    EXTERNAL = "external"


@dataclass(frozen=True)
class VehicleParams:
    """A mid-size passenger car. Sources: typical C-segment data sheets."""

    length_m: float = 4.6
    width_m: float = 1.9
    wheelbase_m: float = 2.8
    rear_overhang_m: float = 0.9  # rear bumper to rear axle
    max_steer_rad: float = 0.61  # 35 deg at the front wheels
    max_steer_rate_radps: float = 1.0  # about 57 deg/s at the wheels
    max_accel_mps2: float = 3.0
    max_decel_mps2: float = 8.0  # full braking on dry asphalt
    max_speed_mps: float = 25.0
    max_reverse_speed_mps: float = 0.0  # priboot's agents never reverse
    speed_gain_per_s: float = 1.5  # target-speed mode: accel = gain x speed error, clipped

    def __post_init__(self) -> None:
        if not 0 < self.wheelbase_m < self.length_m:
            raise PribootError(f"vehicle wheelbase_m must lie in (0, length_m), got {self.wheelbase_m}")
        if not 0 < self.max_steer_rad < math.pi / 2:
            raise PribootError(f"vehicle max_steer_rad must lie in (0, pi/2), got {self.max_steer_rad}")
        for name in ("max_steer_rate_radps", "max_accel_mps2", "max_decel_mps2", "max_speed_mps"):
            if getattr(self, name) <= 0:
                raise PribootError(f"vehicle {name} must be positive, got {getattr(self, name)}")

    @property
    def centre_ahead_of_rear_axle_m(self) -> float:
        return 0.5 * self.length_m - self.rear_overhang_m


@dataclass(frozen=True)
class Control:
    """Direct actuation: steer in [-1, 1] (fraction of max steer, positive = left),
    throttle and brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0


@dataclass(frozen=True)
class SpeedSteer:
    """Target speed (m/s, >= 0) and steer in [-1, 1] (fraction of max steer, positive = left)."""

    target_speed_mps: float
    steer: float = 0.0


Command = Control | SpeedSteer


@dataclass(frozen=True)
class BicycleState:
    """Rear-axle pose, speed and front-wheel angle."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steer_rad: float = 0.0
    accel_mps2: float = 0.0
    yaw_rate_radps: float = 0.0


def _clip(value: float, low: float, high: float) -> float:
    return max(low, min(high, value))


def commanded_accel(params: VehicleParams, state: BicycleState, command: Command) -> float:
    if isinstance(command, SpeedSteer):
        error = max(0.0, command.target_speed_mps) - state.speed_mps
        return _clip(params.speed_gain_per_s * error, -params.max_decel_mps2, params.max_accel_mps2)
    throttle = _clip(command.throttle, 0.0, 1.0)
    brake = _clip(command.brake, 0.0, 1.0)
    return throttle * params.max_accel_mps2 - brake * params.max_decel_mps2


def step_bicycle(params: VehicleParams, state: BicycleState, command: Command, dt_s: float) -> BicycleState:
    """Advance the bicycle by dt_s under one command."""
    target_steer = _clip(command.steer, -1.0, 1.0) * params.max_steer_rad
    max_delta = params.max_steer_rate_radps * dt_s
    steer_end = state.steer_rad + _clip(target_steer - state.steer_rad, -max_delta, max_delta)

    accel = commanded_accel(params, state, command)
    speed_end = _clip(state.speed_mps + accel * dt_s, -params.max_reverse_speed_mps, params.max_speed_mps)
    # Braking stops at zero rather than reversing; the realised accel is what happened.
    accel = (speed_end - state.speed_mps) / dt_s

    speed_mean = 0.5 * (state.speed_mps + speed_end)
    distance_m = speed_mean * dt_s
    curvature = math.tan(0.5 * (state.steer_rad + steer_end)) / params.wheelbase_m
    dyaw = distance_m * curvature
    if abs(dyaw) < 1e-9:
        dx, dy = distance_m * math.cos(state.yaw_rad), distance_m * math.sin(state.yaw_rad)
    else:
        radius = 1.0 / curvature
        dx = radius * (math.sin(state.yaw_rad + dyaw) - math.sin(state.yaw_rad))
        dy = radius * (math.cos(state.yaw_rad) - math.cos(state.yaw_rad + dyaw))
    return BicycleState(
        x_m=state.x_m + dx,
        y_m=state.y_m + dy,
        yaw_rad=math.remainder(state.yaw_rad + dyaw, 2 * math.pi),
        speed_mps=speed_end,
        steer_rad=steer_end,
        accel_mps2=accel,
        yaw_rate_radps=dyaw / dt_s,
    )


def centre_pose(params: VehicleParams, state: BicycleState) -> tuple[float, float, float]:
    ahead = params.centre_ahead_of_rear_axle_m
    return (
        state.x_m + ahead * math.cos(state.yaw_rad),
        state.y_m + ahead * math.sin(state.yaw_rad),
        state.yaw_rad,
    )


def state_from_centre(params: VehicleParams, x_m: float, y_m: float, yaw_rad: float, speed_mps: float) -> BicycleState:
    ahead = params.centre_ahead_of_rear_axle_m
    return BicycleState(
        x_m=x_m - ahead * math.cos(yaw_rad),
        y_m=y_m - ahead * math.sin(yaw_rad),
        yaw_rad=yaw_rad,
        speed_mps=speed_mps,
    )


def pure_pursuit_steer(params: VehicleParams, aim_x_m: float, aim_y_m: float) -> float:
    """Steer in [-1, 1] that puts the rear axle on the arc through an aim point, the point given
    in the frame of the vehicle's centre (x forward, y left)."""
    x = aim_x_m + params.centre_ahead_of_rear_axle_m  # to the rear axle
    distance = max(1e-3, math.hypot(x, aim_y_m))
    steer_rad = math.atan2(2.0 * params.wheelbase_m * (aim_y_m / distance), distance)
    return _clip(steer_rad / params.max_steer_rad, -1.0, 1.0)
