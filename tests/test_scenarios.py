"""Scenarios: route files that hold them, their timeouts as the scorer counts them, and each
kind driven: the labeller passes it where `blind` collides or times out."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from logs.errors import PribootError
from metrics.context import RouteContext, ScenarioSpan
from metrics.events import InfractionKind as K
from metrics.scenario_timeouts import ScenarioTimeouts
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.scenarios import KINDS, SCENARIO_KINDS
from priboot.scenarios.base import lane_at
from priboot.scenarios.placement import place_scenarios
from priboot.scenarios.spec import kind_spec, scenario_from_dict
from priboot.sim.routes import load_routes, sample_routes, save_routes, validate_route
from tests.test_metrics import make_frame, run

ROUTE = {"id": "a", "town": "grid", "edges": ["A0A1", "A1A2"]}


def _route_file(tmp_path, scenarios, version=2):
    path = tmp_path / "routes.json"
    route = {**ROUTE, "scenarios": scenarios} if scenarios is not None else ROUTE
    path.write_text(json.dumps({"format": "priboot-routes", "version": version, "routes": [route]}))
    return path


def test_a_scenario_is_read_with_its_kinds_defaults_and_written_back_in_full(tmp_path):
    path = _route_file(tmp_path, [{"kind": "ParkedObstacle", "trigger_m": 20, "params": {"distance_m": 30.0}}])
    (route,) = load_routes(path)
    (spec,) = route.scenarios
    assert spec.kind == "Accident"  # the alias names the kind
    assert spec.trigger_m == 20.0 and spec.timeout_s == KINDS["Accident"].timeout_s
    assert spec.clear_m == pytest.approx(20.0 + KINDS["Accident"].clear_after_m(KINDS["Accident"].Params(30.0)))
    out = tmp_path / "again.json"
    save_routes([route], out)
    written = json.loads(out.read_text())
    assert written["version"] == 2 and written["routes"][0]["scenarios"][0]["params"] == {"distance_m": 30.0}
    assert load_routes(out) == [route]


def test_a_version_1_route_file_still_reads(tmp_path):
    (route,) = load_routes(_route_file(tmp_path, None, version=1))
    assert route.scenarios == () and route.edges == ("A0A1", "A1A2")


@pytest.mark.parametrize(
    ("scenarios", "message"),
    [
        ([{"kind": "Meteor", "trigger_m": 5}], "unknown scenario kind 'Meteor'; known: Accident"),
        ([{"trigger_m": 5}], "unknown scenario kind None"),
        ([{"kind": "Accident"}], "lacks 'trigger_m'"),
        ([{"kind": "Accident", "trigger_m": "5"}], "trigger_m must be a number"),
        ([{"kind": "Accident", "trigger_m": -5}], "trigger_m must be >= 0"),
        ([{"kind": "Accident", "trigger_m": 5, "params": {"size": 2}}], r"unknown parameter\(s\) \['size'\]"),
        ([{"kind": "Accident", "trigger_m": 5, "params": {"distance_m": "far"}}], "distance_m must be like 40.0"),
        ([{"kind": "Accident", "trigger_m": 5, "params": {"distance_m": -1.0}}], "distance_m must be positive"),
        ([{"kind": "Accident", "trigger_m": 5, "clear_m": 4}], "clear_m .* must lie beyond trigger_m"),
        ([{"kind": "Accident", "trigger_m": 5, "timeout_s": 0}], "timeout_s must be positive"),
        ([{"kind": "Accident", "trigger_m": 5, "when": 1}], r"unknown key\(s\) \['when'\]"),
        (
            [{"kind": "Accident", "trigger_m": 50}, {"kind": "Accident", "trigger_m": 5}],
            "in the order of their trigger",
        ),
        ("Accident", "scenarios must be a list"),
    ],
)
def test_malformed_scenarios_are_refused_with_the_file_named(tmp_path, scenarios, message):
    path = _route_file(tmp_path, scenarios)
    with pytest.raises(PribootError, match=message) as info:
        load_routes(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_scenario_clearing_beyond_the_route_end_is_refused(grid_town):
    route = sample_routes(grid_town, 1, min_length_m=200.0, seed=1, density="empty")[0]
    length_m = build_route_path(grid_town, route.edges, route.start_offset_m).length_m
    late = replace(route, scenarios=(kind_spec("Accident", length_m - 10.0),))
    with pytest.raises(PribootError, match="beyond the route's end"):
        validate_route(grid_town, late)


@pytest.mark.slow
def test_placed_scenarios_lie_at_valid_points_in_order_without_overlap(grid_town):
    routes = sample_routes(grid_town, 6, min_length_m=400.0, seed=4, density="empty")
    # the grid has no room for a yield to an emergency vehicle (two lanes the same way for 80 m)
    left_out = ("OppositeVehicleTakingPriority", "YieldToEmergencyVehicle")
    kinds = [k.name for k in SCENARIO_KINDS if k.name not in left_out]
    placed = place_scenarios(grid_town, routes, kinds, seed=0)
    assert place_scenarios(grid_town, routes, kinds, seed=0) == placed  # deterministic for a seed
    for route in placed:
        validate_route(grid_town, route)
        path = build_route_path(grid_town, route.edges, route.start_offset_m)
        for a, b in zip(route.scenarios, route.scenarios[1:], strict=False):
            assert a.clear_m < b.trigger_m
        for spec in route.scenarios:
            kind = KINDS[spec.kind]
            assert spec.trigger_m in kind.trigger_points(grid_town, path, kind.parse_params(spec.params))
    assert {s.kind for r in placed for s in r.scenarios} == set(kinds)


def test_a_kind_with_no_room_on_any_route_is_an_error_naming_it(grid_town):
    route = sample_routes(grid_town, 1, min_length_m=100.0, seed=4, density="empty")[0]
    one_edge = replace(route, edges=route.edges[:1])  # no junction on it: no light to run
    with pytest.raises(PribootError, match="no route on 'grid' has room for scenario kind.*RunningRedLight"):
        place_scenarios(grid_town, [one_edge], ["OppositeVehicleRunningRedLight"], seed=0)


@pytest.fixture(scope="module")
def timeout_context(grid_town, grid_routes):
    route = grid_routes[0]
    spans = (ScenarioSpan(0, "Accident", 100.0, 150.0, 60.0), ScenarioSpan(1, "HardBreakRoute", 200.0, 260.0, 30.0))
    return RouteContext(route.id, grid_town, route.edges, build_route_path(grid_town, route.edges), scenarios=spans)


def _drive(progress_at):
    return [make_frame(t / 10, 0.0, 0.0, 0.0, progress=progress_at(t / 10)) for t in range(0, 3000)]


def test_a_scenario_not_passed_within_its_timeout_is_one_event_and_one_passed_in_time_is_none(timeout_context):
    # at 5 m/s the ego reaches the first trigger at 20 s and stands 10 m past it until 90 s
    stuck = run(ScenarioTimeouts(timeout_context), _drive(lambda t: min(5.0 * t, 110.0) if t < 90 else 110 + 5 * t))
    assert [(e.kind, e.other_id, e.time_s) for e in stuck] == [(K.SCENARIO_TIMEOUT, "0", pytest.approx(80.0))]
    assert stuck[0].other_class == "Accident"
    assert run(ScenarioTimeouts(timeout_context), _drive(lambda t: 5.0 * t)) == []  # 10 s and 12 s to pass


def test_the_routes_sample_command_places_scenarios_and_refuses_an_unknown_kind(tmp_path):
    out = tmp_path / "r.json"
    cmd = [sys.executable, "-m", "priboot", "routes", "sample", "--town", "grid", "--count", "2", "--out", str(out)]
    bad = subprocess.run([*cmd, "--scenarios", "Accident,Meteor"], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "unknown scenario kind 'Meteor'" in bad.stderr and not out.exists()
    good = subprocess.run([*cmd, "--scenarios", "HardBreakRoute"], capture_output=True, text=True, timeout=120)
    assert good.returncode == 0, good.stderr
    assert all(s.kind == "HardBreakRoute" for r in load_routes(out) for s in r.scenarios)
    assert sum(len(r.scenarios) for r in load_routes(out)) == 2


def test_scenario_specs_compare_by_value():
    a = scenario_from_dict({"kind": "HardBreakRoute", "trigger_m": 10})
    assert a == kind_spec("HardBreakRoute", 10.0) and hash(a) == hash(kind_spec("HardBreakRoute", 10.0))


# ---- each kind driven --------------------------------------------------------------------------
# The labeller passes (no collision, no timeout); `blind` (the route at the limit, nothing
# else seen) collides or times out.
DRIVEN = [
    "Accident",
    "ConstructionObstacle",
    "DynamicObjectCrossing",
    "HardBreakRoute",
    "OppositeVehicleRunningRedLight",
    "OppositeVehicleTakingPriority",
    "ParkingExit",
    "StaticCutIn",
    "YieldToEmergencyVehicle",
]
FAILURE = {
    K.COLLISION_PEDESTRIAN, K.COLLISION_VEHICLE, K.COLLISION_LAYOUT, K.SCENARIO_TIMEOUT, K.YIELD_EMERGENCY_VEHICLE
}  # fmt: skip
# The kinds that need what the grid lacks: towns that have it
KIND_TOWNS = {
    "StaticCutIn": ("arterial", 250.0),
    "YieldToEmergencyVehicle": ("random", 400.0),
    "OppositeVehicleTakingPriority": ("spider", 250.0),  # the grid's junctions all have lights
}


def _scenario_route(town, kind, min_length_m=250.0):
    routes = sample_routes(town, 12, min_length_m=min_length_m, seed=7, density="empty")
    for route in routes:
        path = build_route_path(town, route.edges, route.start_offset_m)
        points = KINDS[kind].trigger_points(town, path, KINDS[kind].parse_params({}))
        if points:
            return replace(route, scenarios=(kind_spec(kind, points[len(points) // 2]),))
    raise AssertionError(f"no grid route has room for {kind}")


def _scenario_events(town, route, agent):
    from priboot.sim.agents import make_agent
    from priboot.sim.runner import drive_route

    result = drive_route(town, route, make_agent(agent))
    return result, [e for e in result.outcome.events if e.kind in FAILURE]  # no other traffic on "empty"


@pytest.mark.slow
@pytest.mark.parametrize("kind", DRIVEN)
def test_the_labeller_passes_each_kind_and_blind_fails_it(grid_town, kind):
    name, length_m = KIND_TOWNS.get(kind, ("grid", 250.0))
    town = grid_town if name == "grid" else Town.load(name)
    route = _scenario_route(town, kind, length_m)
    result, failures = _scenario_events(town, route, "labeller")
    assert failures == [] and result.finished, (kind, result.outcome.events)
    _, failures = _scenario_events(town, route, "blind")
    assert failures, f"blind passed {kind}"


def test_a_timed_out_scenario_is_scored_its_actors_removed_and_the_route_goes_on(grid_town, tmp_path):
    """SUMO's driver waits behind the broken-down car on a one-lane road; at the timeout the car
    goes, the drive completes, and the log scores the same timeout again."""
    from metrics.replay import score_log
    from metrics.rules import rule_set
    from priboot.sim.agents import make_agent
    from priboot.sim.recorder import record_drive

    route = _scenario_route(grid_town, "Accident")
    result = record_drive(grid_town, route, make_agent("autopilot"), tmp_path / "drive.mcap")
    timeouts = [e for e in result.outcome.events if e.kind is K.SCENARIO_TIMEOUT]
    assert len(timeouts) == 1 and result.finished
    (spec,) = route.scenarios
    assert timeouts[0].other_class == "Accident" and timeouts[0].time_s > spec.timeout_s
    replayed = score_log(tmp_path / "drive.mcap", rule_set("lb2"), 1.0, {"grid": grid_town})
    assert [(e.kind, e.time_s) for e in replayed.outcome.events] == [(e.kind, e.time_s) for e in result.outcome.events]


def test_the_opposite_lane_is_not_outside_the_route_lanes_during_an_obstacle_scenario_only(grid_town, grid_routes):
    """Leaderboard 2.0 switches its wrong-direction test off while an obstacle scenario runs."""
    import math

    from metrics.lanes import OutsideRouteLanes

    route = grid_routes[0]
    path = build_route_path(grid_town, route.edges)
    frames = []
    for i, s in enumerate(range(5, 40)):  # the ego's place on the lane, heading the wrong way
        p, q = path.point_at(path.start_m + s), path.point_at(path.start_m + s + 1.0)
        yaw = math.atan2(q[1] - p[1], q[0] - p[0]) + math.pi
        frames.append(make_frame(i * 0.1, float(p[0]), float(p[1]), yaw, progress=float(s)))

    def outside(kind):
        span = (ScenarioSpan(0, kind, 0.0, 100.0, 60.0),)
        context = RouteContext(route.id, grid_town, route.edges, path, scenarios=span)
        return [e.kind for e in run(OutsideRouteLanes(context), frames)]

    assert outside("Accident") == []
    assert outside("HardBreakRoute") == [K.OUTSIDE_ROUTE_LANES]


@pytest.mark.slow
def test_a_dataset_job_places_its_scenario_kinds_and_every_frame_says_which_is_under_way(tmp_path):
    import tarfile

    import msgpack

    from datagen.generate import run_job
    from datagen.job import JobSpec, RouteSpec, StoreSpec

    routes = RouteSpec(towns=("grid",), densities=("empty",), seeds=(7,), count=2, min_length_m=250.0,
                       scenarios=("HardBreakRoute",))  # fmt: skip
    job = JobSpec(out=str(tmp_path / "data"), agent="labeller", workers=1, routes=routes,
                  store=StoreSpec(fields=("measurements",)))  # fmt: skip
    run_job(job, progress=False)
    seen = set()
    for shard in sorted((tmp_path / "data" / "shards").glob("*.tar")):
        with tarfile.open(shard) as tar:
            for member in tar.getmembers():
                if member.name.endswith(".mp"):  # as WebDataset's msgpack decoder reads a sample
                    seen.add(msgpack.unpackb(tar.extractfile(member).read())["meta"]["scenario"])
    assert seen == {"", "HardBreakRoute"}


@pytest.mark.slow
def test_bootstrapping_rounds_drive_routes_with_the_asked_scenario_kinds(grid_town, tmp_path):
    from priboot.expert.rounds import round_routes
    from priboot.expert.train_args import TrainArgs

    args = TrainArgs(logs=tmp_path, out=tmp_path / "e.pt", rounds=1, round_routes=3,
                     round_scenarios="HardBreakRoute,Accident")  # fmt: skip
    routes = round_routes([grid_town], args, 1)
    assert len(routes) == 3 and {s.kind for _, r in routes for s in r.scenarios} == {"HardBreakRoute", "Accident"}
    plain = round_routes([grid_town], TrainArgs(logs=tmp_path, out=tmp_path / "e.pt", rounds=1, round_routes=3), 1)
    assert [r.edges for _, r in plain] == [r.edges for _, r in routes] and all(not r.scenarios for _, r in plain)
    with pytest.raises(PribootError, match="unknown scenario kind 'Meteor'"):
        TrainArgs(logs=tmp_path, out=tmp_path / "e.pt", round_scenarios="Meteor")


@pytest.mark.slow  # a CLI subprocess; the fast set stays under 3 min
def test_scenarios_list_names_every_kind_with_its_aliases_and_parameters():
    out = subprocess.run([sys.executable, "-m", "priboot", "scenarios", "list"], capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    for kind in SCENARIO_KINDS:
        assert all(name in out.stdout for name in (kind.name, *kind.aliases))
    assert "distance_m=40.0" in out.stdout


def test_a_detour_swings_out_before_the_obstacles_holds_past_them_and_can_cut_its_way_back_short():
    from priboot.expert.detour import PASS_MARGIN_M, RAMP_M, SHORT_RAMP_M, Detour

    detour = Detour(frozenset({"cone0", "cone1"}), rear_m=100.0, front_m=112.0, offset_m=2.5)
    assert detour.offset_at(detour.start_m) == 0.0 and detour.offset_at(detour.end_m) == 0.0
    held = detour.offset_at(np.arange(100.0 - PASS_MARGIN_M, 112.0 + PASS_MARGIN_M, 0.5))
    assert np.allclose(held, 2.5)  # beside the row of obstacles, the whole offset
    assert detour.end_m == 112.0 + PASS_MARGIN_M + RAMP_M
    short = detour.cut_back(114.0)  # the front passed; a standing car ahead on the line
    assert short.end_m == 114.0 + SHORT_RAMP_M and short.offset_at(114.0) == pytest.approx(2.5)
    assert short.offset_at(114.0 + SHORT_RAMP_M) == 0.0
    assert detour.cut_back(130.0).back_m == detour.back_m  # already on its way back: it begins no later
    assert short.ramp_speed_mps < detour.ramp_speed_mps  # a sharper way back, driven slower


@pytest.mark.slow  # a SUMO world in a child process
def test_a_world_in_a_child_process_abandons_a_scenario_as_the_runner_does(grid_town):
    """A second env in one process runs its world in a child: a timed-out scenario's actors go there too."""
    from priboot.sim.vehicle import EgoDriver
    from priboot.sim.world_process import WorldProcess

    route = _scenario_route(grid_town, "Accident")
    with WorldProcess(grid_town, route, EgoDriver.SUMO) as world:
        for _ in range(3):
            world.step()
        while "scenario0-car" not in world.frame().actors.ids.tolist():  # SUMO's driver drives up to it
            world.step()
        world.abandon_scenario(0)
        world.step()
        assert "scenario0-car" not in world.frame().actors.ids.tolist()


def test_a_car_parks_only_at_the_kerb_of_the_ego_lane(grid_town):
    """ParkingExit's car parks beside the edge's rightmost car lane: never beside a lane with
    another to its right (it would stand in that lane)."""
    from priboot.scenarios.parking_exit import ParkingExit

    arterial = Town.load("arterial")
    params = ParkingExit.Params()
    lanes_seen = set()
    for route in sample_routes(arterial, 12, min_length_m=250.0, seed=7, density="empty"):
        path = build_route_path(arterial, route.edges, route.start_offset_m)
        for point in ParkingExit.trigger_points(arterial, path, params):
            lane_id, _ = lane_at(arterial, path, point + params.distance_m)
            edge_lanes = [ln for ln in arterial.edge_lanes[arterial.lanes[lane_id].edge_id]
                          if "passenger" in arterial.lanes[ln].allowed]  # fmt: skip
            assert edge_lanes[0] == lane_id
            lanes_seen.add(len(edge_lanes))
    assert max(lanes_seen) > 1  # edges of several lanes were met, and only their kerb lane chosen


@pytest.mark.slow
def test_a_parked_car_stands_off_the_lane_in_the_frames_then_pulls_out_in_front(grid_town):
    from priboot.map.geometry import project_onto_polyline
    from priboot.sim.agents import make_agent
    from priboot.sim.runner import drive_route

    route = _scenario_route(grid_town, "ParkingExit")
    seen = []

    def on_frame(frame):
        ids = frame.actors.ids.tolist()
        if "scenario0-car" in ids:
            i = ids.index("scenario0-car")
            speed = float(np.hypot(*frame.actors.velocity_mps[i]))
            seen.append((frame.actors.pose[i, :2].copy(), speed, frame.actors.actor_class[i]))

    result = drive_route(grid_town, route, make_agent("labeller"), on_frame=on_frame)
    assert result.finished and not [e for e in result.outcome.events if e.kind in FAILURE]
    path = build_route_path(grid_town, route.edges, route.start_offset_m)
    offsets = [abs(float(project_onto_polyline(p[None], path.polyline_m)[1][0])) for p, _, _ in seen]
    lane_half_m = 0.5 * grid_town.lanes[path.lane_ids[0]].width_m
    assert seen[0][1] == 0.0 and offsets[0] > lane_half_m + 0.9  # parked: standing, wholly off the lane
    assert all(c == 0 for _, _, c in seen)  # a car in the Frames all along
    assert min(offsets) < 0.3 and max(s for _, s, _ in seen) > 5.0  # then in the lane, driven on by SUMO


def test_a_scenario_car_placed_too_fast_for_the_junction_ahead_still_departs_no_faster_than_asked(grid_town):
    """At a given speed SUMO drops a car for good where it could not brake for an unprioritised
    junction ahead (a HardBreakRoute leader vanished so, and its scenario passed by itself): the
    leader and the cutter depart as fast as is safe there, up to the speed asked."""
    import libsumo

    from priboot.sim.world import World

    route = sample_routes(grid_town, 1, min_length_m=300.0, seed=3, density="empty")[0]
    cars = [c for c in grid_town.connections if "passenger" in grid_town.lanes[c.from_lane].allowed
            and grid_town.lanes[c.from_lane].edge_id not in route.edges]  # fmt: skip
    stop = next(c for c in cars if c.state in ("w", "s"))
    lane = grid_town.lanes[stop.from_lane]
    edges = [lane.edge_id, grid_town.lanes[stop.to_lane].edge_id]
    free = next(c for c in cars if c.from_lane != stop.from_lane)
    free_lane = grid_town.lanes[free.from_lane]
    with World(grid_town, route) as world:
        world.step()

        def add(name, lane_id, position_m, speed_mps, route_edges):
            return world.stage.add_vehicle(name, lane_id, position_m, speed_mps, route_edges, slower_where_unsafe=True)

        # 8 m before an all-way stop at 12 m/s: no car could brake for it
        assert add("close", lane.id, lane.length_m - 8.0, 12.0, edges) == "close"
        free_edges = [free_lane.edge_id, grid_town.lanes[free.to_lane].edge_id]
        add("free", free_lane.id, 0.3 * free_lane.length_m, 4.0, free_edges)
        world.step()
        present = libsumo.vehicle.getIDList()
        assert "close" in present and "free" in present
        assert 0.0 < libsumo.vehicle.getSpeed("close") < 12.0  # SUMO's fastest safe speed there
        assert libsumo.vehicle.getSpeed("free") == pytest.approx(4.0, abs=0.2)  # the speed asked, where safe
        # once inserted, the cap is lifted: the car is SUMO's own again
        assert libsumo.vehicle.getMaxSpeed("free") == libsumo.vehicletype.getMaxSpeed("car") > 4.0
