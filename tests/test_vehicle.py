import math

import pytest

from logs.errors import PribootError
from priboot.sim.vehicle import (
    BicycleState,
    Control,
    SpeedSteer,
    VehicleParams,
    centre_pose,
    state_from_centre,
    step_bicycle,
)

PARAMS = VehicleParams()


def test_constant_steer_traces_the_closed_form_circle():
    steer = 0.2
    speed = 5.0
    state = BicycleState(0.0, 0.0, 0.0, speed, steer_rad=steer)
    command = SpeedSteer(target_speed_mps=speed, steer=steer / PARAMS.max_steer_rad)
    duration_s = 7.3
    for _ in range(int(round(duration_s / 0.1))):
        state = step_bicycle(PARAMS, state, command, 0.1)
    radius = PARAMS.wheelbase_m / math.tan(steer)
    theta = speed * duration_s / radius
    assert state.x_m == pytest.approx(radius * math.sin(theta), abs=1e-9)
    assert state.y_m == pytest.approx(radius * (1 - math.cos(theta)), abs=1e-9)
    assert state.yaw_rad == pytest.approx(math.remainder(theta, 2 * math.pi), abs=1e-9)
    assert state.yaw_rate_radps == pytest.approx(speed / radius)


def test_straight_line_at_constant_speed():
    state = BicycleState(1.0, 2.0, math.pi / 2, 10.0)
    for _ in range(10):
        state = step_bicycle(PARAMS, state, SpeedSteer(10.0, 0.0), 0.1)
    assert (state.x_m, state.y_m) == pytest.approx((1.0, 12.0))


def test_steer_rate_and_steer_angle_are_limited():
    state = BicycleState(0, 0, 0, 5.0)
    state = step_bicycle(PARAMS, state, Control(steer=1.0), 0.1)
    assert state.steer_rad == pytest.approx(PARAMS.max_steer_rate_radps * 0.1)
    for _ in range(50):
        state = step_bicycle(PARAMS, state, Control(steer=5.0), 0.1)
    assert state.steer_rad == pytest.approx(PARAMS.max_steer_rad)


def test_acceleration_limits_and_braking_stops_without_reversing():
    state = BicycleState(0, 0, 0, 0.0)
    state = step_bicycle(PARAMS, state, Control(throttle=1.0), 0.1)
    assert state.speed_mps == pytest.approx(PARAMS.max_accel_mps2 * 0.1)
    state = BicycleState(0, 0, 0, 0.5)
    state = step_bicycle(PARAMS, state, Control(brake=1.0), 0.1)
    assert state.speed_mps == 0.0
    assert state.accel_mps2 == pytest.approx(-5.0)
    state = step_bicycle(PARAMS, state, SpeedSteer(0.0), 0.1)
    assert state.speed_mps == 0.0 and state.x_m == pytest.approx(0.025, abs=1e-9)


def test_centre_and_rear_axle_round_trip():
    state = state_from_centre(PARAMS, 3.0, 4.0, 1.0, 2.0)
    assert centre_pose(PARAMS, state) == pytest.approx((3.0, 4.0, 1.0))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"wheelbase_m": 5.0}, r"vehicle wheelbase_m must lie in \(0, length_m\), got 5.0"),
        ({"max_steer_rad": 2.0}, r"vehicle max_steer_rad must lie in \(0, pi/2\), got 2.0"),
        ({"max_decel_mps2": 0.0}, "vehicle max_decel_mps2 must be positive, got 0.0"),
    ],
)
def test_invalid_params_are_refused_with_the_error_users_are_shown(change, message):
    with pytest.raises(PribootError, match=message):  # the CLI prints PribootError on one line
        VehicleParams(**change)
