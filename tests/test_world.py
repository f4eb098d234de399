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


def _background_distances_m(world: World) -> np.ndarray:
    xy = world._ego_xy()
    ids = [v for v in libsumo.vehicle.getIDList() if v != EGO_ID]
    points = [libsumo.vehicle.getPosition(v) for v in ids] + [libsumo.person.getPosition(p)
                                                              for p in libsumo.person.getIDList()]  # fmt: skip
    return np.hypot(*(np.array(points).reshape(-1, 2) - xy).T)


def test_a_town_populated_whole_keeps_the_densitys_count_over_all_its_road(grid_town, grid_routes):
    with World(grid_town, grid_routes[0], EgoDriver.SUMO) as world:
        assert world._disc is None  # 8.9 km of road: a small town
        km = grid_town.total_road_length_m / 1000.0
        assert (world._target_vehicles, world._target_pedestrians) == (round(5 * km), round(6 * km))


def test_a_big_network_keeps_its_traffic_on_a_disc_around_the_ego_at_the_densitys_rate(grid_town, grid_routes):
    from priboot.sim.population import REMOVAL_MARGIN_M

    config = WorldConfig(whole_network_max_km=0.0, population_radius_m=150.0)  # grid as if it were a city
    radius_m = config.population_radius_m
    with World(grid_town, grid_routes[1], EgoDriver.SUMO, config) as world:
        assert world._disc is not None
        whole = round(5 * grid_town.total_road_length_m / 1000.0)
        counts = []
        for step in range(600):
            world.step()
            if world.ego_arrived:
                break
            if step % 10 == 9:  # just after a top-up: nothing is left beyond the disc and its margin
                assert _background_distances_m(world).max(initial=0.0) <= radius_m + REMOVAL_MARGIN_M + 15.0
                km = world._disc.road_km(world._ego_xy())
                counts.append((libsumo.vehicle.getIDCount() - 1, round(5 * km)))
        assert step > 300
        vehicles, targets = np.array(counts).T
        assert targets.max() < whole  # the disc holds less road than the town ...
        assert np.all(vehicles <= targets + 3) and np.mean(vehicles) >= 0.7 * np.mean(targets)  # ... at its rate


def test_a_population_disc_inside_the_frame_radius_is_refused():
    with pytest.raises(PribootError, match="population_radius_m must exceed frame_radius_m"):
        WorldConfig(population_radius_m=50.0)
