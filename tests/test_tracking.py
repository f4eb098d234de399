"""The rollout steering controller (priboot.expert.tracking): what it steers for a path, and that it
tracks bends on the car's own steering better than pure pursuit."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from logs.errors import PribootError
from priboot.expert.policy import steer_along_path
from priboot.expert.tracking import TrackingConfig, steer_by_rollout
from priboot.sim.vehicle import VehicleParams, pure_pursuit_steer

VEHICLE = VehicleParams()
DISTANCES = 1.5 * np.arange(1, 11)


def _arc_from_centre(radius_m: float) -> np.ndarray:
    """Path points (ego frame, from the centre) where the centre goes with the rear axle on a left
    circle of radius_m through the car's pose: the car is on the path, along it."""
    c, angles = VEHICLE.centre_ahead_of_rear_axle_m, DISTANCES / radius_m
    rear = np.stack([-c + radius_m * np.sin(angles), radius_m * (1 - np.cos(angles))], axis=1)
    return rear + c * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def test_a_straight_path_on_the_car_keeps_the_wheels_straight_and_a_mirrored_path_mirrors_the_steer():
    straight = np.stack([DISTANCES, np.zeros(10)], axis=1)
    assert steer_by_rollout(straight, 10.0, 0.0, VEHICLE) == pytest.approx(0.0, abs=0.01)
    left = straight + [0.0, 1.0]  # the path 1 m to the left
    steer = steer_by_rollout(left, 10.0, 0.0, VEHICLE)
    assert steer > 0.02
    assert steer_by_rollout(left * [1, -1], 10.0, 0.0, VEHICLE) == pytest.approx(-steer, abs=1e-9)


def test_on_an_arc_with_the_wheels_already_turned_it_holds_the_arcs_steer():
    for radius in (8.0, 20.0):
        exact = math.atan(VEHICLE.wheelbase_m / radius) / VEHICLE.max_steer_rad
        held = steer_by_rollout(_arc_from_centre(radius), 7.0, exact * VEHICLE.max_steer_rad, VEHICLE)
        assert held == pytest.approx(exact, rel=0.2)


def test_below_its_speed_or_without_a_path_it_leaves_the_car_to_pure_pursuit():
    path = _arc_from_centre(10.0)
    assert steer_by_rollout(path, 0.5, 0.0, VEHICLE) is None
    assert steer_by_rollout(np.zeros((10, 2)), 5.0, 0.0, VEHICLE) is None
    assert steer_by_rollout(np.full((10, 2), np.nan), 5.0, 0.0, VEHICLE) is None
    aim = path[0]  # 1.5 m is under the 3 m minimum lookahead: pure pursuit aims at the point 3 m along
    slow = steer_along_path(path, 0.5, VEHICLE, steer_rad=0.0)
    assert slow == steer_along_path(path, 0.5, VEHICLE)
    assert slow != pure_pursuit_steer(VEHICLE, float(aim[0]), float(aim[1]))


def test_a_bad_tracking_config_is_refused_with_the_field_named():
    with pytest.raises(PribootError, match="switch_steps"):
        TrackingConfig(steps=6, switch_steps=7)
    with pytest.raises(PribootError, match="horizon_s"):
        TrackingConfig(horizon_s=0.0)


def _tracking_benchmark():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "tracking.py"
    spec = importlib.util.spec_from_file_location("tracking_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("radius_m, lateral_mps2", [(8.0, 5.0), (4.5, 4.0)])
def test_in_closed_loop_it_tracks_a_junction_turn_closer_than_pure_pursuit(radius_m, lateral_mps2):
    """A 90 degree turn at the bend's speed, on the world's bicycle: the centre strays less and
    the footprint swings less far beyond the line (what a layout collision is made of)."""
    bench = _tracking_benchmark()
    course = bench.arc_course([(radius_m, math.pi / 2)])
    speed = math.sqrt(lateral_mps2 * radius_m)
    pursuit_worst, pursuit_reach, _ = bench.drive(course, speed, "pursuit", VEHICLE)
    rollout_worst, rollout_reach, _ = bench.drive(course, speed, "rollout", VEHICLE)
    assert rollout_worst < pursuit_worst
    assert rollout_reach < 0.9 * pursuit_reach


def test_the_expert_policy_steers_by_the_rollout_from_the_wheel_angle_its_measurements_carry():
    from priboot.expert.features import LAYOUT
    from priboot.expert.policy import ExpertPolicy

    inputs = np.load(Path(__file__).parent / "fixtures" / "expert_inputs.npz")
    policy = ExpertPolicy.load(runtime="torch")
    policy.steering = "rollout"
    moving = [k for k, m in enumerate(inputs["measurements"]) if LAYOUT.speed_mps(m) > 2.0][:4]
    assert moving, "the fixture has no moving sample"
    bev, meas = inputs["bev_u8"][moving], inputs["measurements"][moving]
    for action, m in zip(policy.act(bev, meas), meas, strict=True):
        expected = steer_by_rollout(action.waypoints_m, LAYOUT.speed_mps(m), LAYOUT.steer_rad(m), policy.vehicle)
        assert action.command.steer == pytest.approx(expected)
    policy.steering = "pursuit"
    for action, m in zip(policy.act(bev, meas), meas, strict=True):
        pursuit = steer_along_path(action.waypoints_m, LAYOUT.speed_mps(m), policy.vehicle)
        assert action.command.steer == pytest.approx(pursuit)
