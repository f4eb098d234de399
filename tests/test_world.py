import math

import libsumo
import numpy as np
import pytest

from logs.errors import PribootError
from logs.frame import ActorClass, SignalState
from priboot.sim.agents import make_agent
from priboot.sim.routes import Route
from priboot.sim.runner import drive_route
from priboot.sim.vehicle import SpeedSteer
from priboot.sim.world import EGO_ID, EgoDriver, World, WorldConfig


def test_autopilot_finishes_a_route_at_regular_density_without_teleport(grid_town, grid_routes):
    result = drive_route(grid_town, grid_routes[0], make_agent("autopilot"))
    assert result.finished and result.end_reason == "completed"
    assert result.teleports == 0
    assert result.completion_pct == pytest.approx(100.0)
    assert 0 < result.duration_s < 300


def _frames(town, route, n, driver=EgoDriver.SUMO):
    with World(town, route, driver) as world:
        frames = []
        for _ in range(n):
            frames.append(world.frame())
            world.step(SpeedSteer(5.0, 0.0) if driver is EgoDriver.EXTERNAL else None)
    return frames


def test_same_seed_gives_the_same_frames_and_another_seed_does_not(grid_town, grid_routes):
    route = grid_routes[1]
    first = _frames(grid_town, route, 150)
    second = _frames(grid_town, route, 150)
    assert first == second
    other = _frames(grid_town, Route(**{**route.__dict__, "seed": route.seed + 1}), 150)
    assert other != first


def test_frames_hold_actors_of_several_classes_signals_and_route_progress(grid_town, grid_routes):
    frames = _frames(grid_town, grid_routes[2], 400)
    classes = {int(c) for f in frames for c in f.actors.actor_class}
    assert {ActorClass.CAR, ActorClass.PEDESTRIAN} <= classes
    assert any(len(f.signals) for f in frames)
    assert {SignalState(s) for f in frames for s in f.signals.state} & {SignalState.RED, SignalState.GREEN_PRIORITY}
    radius = WorldConfig().frame_radius_m
    for f in frames[::50]:
        d = np.linalg.norm(f.actors.pose[:, :2] - [f.ego.x_m, f.ego.y_m], axis=1)
        assert np.all(d <= radius + 15.0)  # context radius is measured to SUMO's front bumper
        assert EGO_ID not in f.actors.ids
    progress = [f.route.distance_along_m for f in frames]
    assert progress[-1] > progress[0] + 20 and np.all(np.diff(progress) > -0.5)
    assert all(abs(f.route.lateral_offset_m) < 2.0 for f in frames)


def test_external_ego_stands_where_the_bicycle_model_put_it(grid_town, grid_routes):
    """The move is issued before SUMO steps, so after step() SUMO agrees with the model."""
    with World(grid_town, grid_routes[0], EgoDriver.EXTERNAL) as world:
        for _ in range(30):
            world.step(SpeedSteer(6.0, 0.0))
            frame = world.frame()
            fx, fy = libsumo.vehicle.getPosition(EGO_ID)
            angle = libsumo.vehicle.getAngle(EGO_ID)
            length = world.config.vehicle.length_m
            assert fx == pytest.approx(frame.ego.x_m + 0.5 * length * math.cos(frame.ego.yaw_rad), abs=1e-6)
            assert fy == pytest.approx(frame.ego.y_m + 0.5 * length * math.sin(frame.ego.yaw_rad), abs=1e-6)
            assert math.remainder(angle - (90 - math.degrees(frame.ego.yaw_rad)), 360) == pytest.approx(0, abs=1e-6)
        assert frame.ego.speed_mps > 2.5
        assert frame.route.distance_along_m > 5.0


def test_a_second_world_in_one_process_is_refused(grid_town, grid_routes):
    with World(grid_town, grid_routes[0], config=WorldConfig(warmup_s=0)):
        with pytest.raises(PribootError, match="one simulation per process.*separate processes"):
            World(grid_town, grid_routes[1])
    # once closed, a new world opens fine
    with World(grid_town, grid_routes[1], config=WorldConfig(warmup_s=0)) as world:
        world.step()


def test_external_ego_needs_a_command(grid_town, grid_routes):
    with World(grid_town, grid_routes[0], EgoDriver.EXTERNAL, WorldConfig(warmup_s=0)) as world:
        with pytest.raises(PribootError, match="needs a command"):
            world.step(None)


def test_empty_density_has_no_background_traffic(grid_town, grid_routes):
    route = Route(**{**grid_routes[0].__dict__, "density": "empty"})
    frames = _frames(grid_town, route, 50)
    assert all(len(f.actors) == 0 for f in frames)


def test_unknown_density_is_refused(grid_town, grid_routes):
    with pytest.raises(PribootError, match="unknown density 'rush'"):
        Route(**{**grid_routes[0].__dict__, "density": "rush"})
