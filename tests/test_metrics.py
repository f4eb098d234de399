"""Scoring: formulas with hand-computed numbers, each detector on a constructed scenario."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from logs.errors import PribootError
from logs.frame import ActorClass, Actors, EgoState, Frame, RouteProgress, SignalLinks, SignalState
from metrics.collisions import ActorCollisions, LayoutCollisions
from metrics.context import RouteContext, route_budget_s
from metrics.events import Infraction
from metrics.events import InfractionKind as K
from metrics.lanes import OutsideRouteLanes
from metrics.leaderboard_reference import leaderboard_min_speed_pcts
from metrics.monitor import RouteMonitor
from metrics.route_end import Blocked, RouteDeviation, RouteTimeout
from metrics.rules import rule_set
from metrics.scores import infraction_rate_score, penalty, score_route
from metrics.traffic_control import RedLights, StopSigns
from metrics.traffic_speed import EmergencyVehicleYield, MinimumSpeed
from priboot.map.route_path import build_route_path

LB2 = rule_set("lb2")


def event(kind: K, pct: float | None = None, t: float = 0.0) -> Infraction:
    return Infraction(kind, t, 0.0, 0.0, "test", percentage=pct, distance_m=None if pct is None else 1.0)


# ---- formulas -------------------------------------------------------------------------
def test_priboot_case_same_rate_same_irs_while_ds_falls_with_length():
    short = score_route(100.0, 5000.0, [event(K.COLLISION_VEHICLE)], LB2)
    long = score_route(100.0, 10000.0, [event(K.COLLISION_VEHICLE)] * 2, LB2)
    assert short.driving_score == pytest.approx(60.0)
    assert long.driving_score == pytest.approx(36.0)
    expected_irs = 100.0 * math.exp(-1.0 * (1 / 5.0) * (1 - 0.6))
    assert short.infraction_rate_score == pytest.approx(expected_irs)
    assert long.infraction_rate_score == pytest.approx(expected_irs)
    assert short.infractions_per_km[K.COLLISION_VEHICLE.value] == pytest.approx(0.2)


def test_lb2_penalty_multiplies_factors_outside_share_and_min_speed():
    events = [event(K.COLLISION_PEDESTRIAN), event(K.RED_LIGHT), event(K.RED_LIGHT), event(K.STOP_SIGN)]
    assert penalty(events, LB2) == pytest.approx(0.5 * 0.7 * 0.7 * 0.8)
    events += [event(K.OUTSIDE_ROUTE_LANES, 10.0), event(K.MIN_SPEED, 80.0), event(K.YIELD_EMERGENCY_VEHICLE)]
    assert penalty(events, LB2) == pytest.approx(0.5 * 0.7 * 0.7 * 0.8 * 0.9 * (1 - 0.3 * 0.2) * 0.7)
    # route-ending events cost completion, not a factor
    assert penalty([event(K.VEHICLE_BLOCKED), event(K.ROUTE_DEVIATION), event(K.ROUTE_TIMEOUT)], LB2) == 1.0


def test_other_rule_sets_differ_as_documented():
    events = [event(K.COLLISION_PEDESTRIAN), event(K.RED_LIGHT), event(K.OUTSIDE_ROUTE_LANES, 10.0),
              event(K.MIN_SPEED, 50.0), event(K.YIELD_EMERGENCY_VEHICLE)]  # fmt: skip
    assert penalty(events, rule_set("lb21")) == pytest.approx(0.9 / (1 + 1.0 + 0.4 + 0.4 * 0.5 + 0.4))
    assert penalty(events, rule_set("bench2drive")) == pytest.approx(0.5 * 0.7 * 0.9 * 0.7)
    assert penalty(events, rule_set("lb1")) == pytest.approx(0.5 * 0.7 * 0.9)
    flow = rule_set("lb2-flow")  # lb2's factors; only the minimum-speed reference differs
    assert penalty(events, flow) == penalty(events, rule_set("lb2"))
    assert (flow.min_speed_reference, rule_set("lb2").min_speed_reference) == ("flow", "leaderboard")
    with pytest.raises(Exception, match="unknown rule set 'lb9'"):
        rule_set("lb9")


def test_irs_uses_km_driven_and_lambda():
    events = [event(K.RED_LIGHT)]
    # half of a 2 km route driven: 1 km, one red light
    assert infraction_rate_score(50.0, 2000.0, events, LB2, 1.0) == pytest.approx(50.0 * math.exp(-0.3))
    assert infraction_rate_score(50.0, 2000.0, events, LB2, 2.0) == pytest.approx(50.0 * math.exp(-0.6))
    assert infraction_rate_score(50.0, 2000.0, events, LB2, 0.0) == pytest.approx(50.0)
    assert infraction_rate_score(0.0, 2000.0, events, LB2) == 0.0


# ---- constructed scenarios ---------------------------------------------------------------
def make_frame(t, x, y, yaw, speed=5.0, progress=0.0, lateral=0.0, actors=None, signals=None, length=500.0):
    ego = EgoState(x, y, yaw, speed, 0.0, 0.0, 0.0, 4.6, 1.9)
    return Frame(
        step=int(round(t * 10)),
        time_s=t,
        ego=ego,
        actors=actors if actors is not None else Actors.empty(),
        signals=signals if signals is not None else SignalLinks.empty(),
        route=RouteProgress(progress, length, lateral),
    )


def make_actors(ids, classes, poses, speeds=None, extents=None, blue=None):
    n = len(ids)
    poses = np.array(poses, float).reshape(n, 3)
    speeds = np.zeros(n) if speeds is None else np.asarray(speeds, float)
    velocity = np.stack([speeds * np.cos(poses[:, 2]), speeds * np.sin(poses[:, 2])], axis=1)
    return Actors(
        ids=np.array(ids, dtype=str),
        actor_class=np.array(classes, np.uint8),
        pose=poses,
        velocity_mps=velocity,
        extent_m=np.array(extents if extents is not None else [[4.5, 1.8]] * n, float).reshape(n, 2),
        blue_light=np.array(blue if blue is not None else [False] * n, bool),
    )


@pytest.fixture(scope="module")
def grid_context(grid_town, grid_routes):
    route = grid_routes[0]
    return RouteContext(route.id, grid_town, route.edges, build_route_path(grid_town, route.edges))


def run(detector, frames):
    events, previous = [], None
    for frame in frames:
        events += detector.update(frame, previous)
        previous = frame
    return events + detector.finish(previous)


def test_overlapping_footprints_count_once_per_contact(grid_context):
    def frames(gaps):  # the car 3 m ahead of the ego (overlapping) except during the gaps
        out = []
        for i in range(120):
            t = i * 0.1
            apart = any(a <= t < b for a, b in gaps)
            car_x = 30.0 if apart else 3.0
            out.append(make_frame(t, 0.0, 0.0, 0.0, actors=make_actors(["v1"], [ActorClass.CAR], [[car_x, 0.5, 0.2]])))
        return out

    assert [e.kind for e in run(ActorCollisions(grid_context), frames([]))] == [K.COLLISION_VEHICLE]
    assert len(run(ActorCollisions(grid_context), frames([(2.0, 4.0)]))) == 1  # apart 2 s: the same contact
    assert len(run(ActorCollisions(grid_context), frames([(2.0, 8.5)]))) == 2  # apart 6.5 s: a new one
    far = [make_frame(0.0, 0.0, 0.0, 0.0, actors=make_actors(["v1"], [ActorClass.CAR], [[4.7, 0.0, 0.0]]))]
    assert run(ActorCollisions(grid_context), far) == []  # 0.15 m gap between bumpers
    walker = make_actors(["p1"], [ActorClass.PEDESTRIAN], [[2.0, 1.0, 1.5]], extents=[[0.3, 0.5]])
    hit = run(ActorCollisions(grid_context), [make_frame(0.0, 0.0, 0.0, 0.0, actors=walker)])
    assert [(e.kind, e.other_id, e.other_class) for e in hit] == [(K.COLLISION_PEDESTRIAN, "p1", "pedestrian")]


def test_leaving_the_road_is_a_layout_collision(grid_context, grid_town):
    lane = grid_town.lanes[grid_context.path.lane_ids[0]]
    (x0, y0), (x1, y1) = lane.shape_m[0], lane.shape_m[-1]
    yaw = math.atan2(y1 - y0, x1 - x0)
    mx, my = (x0 + x1) / 2, (y0 + y1) / 2
    on_lane = [make_frame(i * 0.1, mx, my, yaw) for i in range(10)]
    assert run(LayoutCollisions(grid_context), on_lane) == []
    # 4 m to the right of the rightmost lane's centre: over the sidewalk
    off = [make_frame(i * 0.1, mx + 4.0 * math.sin(yaw), my - 4.0 * math.cos(yaw), yaw) for i in range(10)]
    events = run(LayoutCollisions(grid_context), off)
    assert [e.kind for e in events] == [K.COLLISION_LAYOUT]


def _approach(line_mid, direction, offsets_m, speeds, t0=0.0):
    """Frames with the ego's front bumper at `offsets_m` along `direction` from a stop line."""
    yaw = math.atan2(direction[1], direction[0])
    frames = []
    for i, (d, v) in enumerate(zip(offsets_m, speeds, strict=True)):
        centre = line_mid + (d - 2.3) * direction
        frames.append(make_frame(t0 + i * 0.5, float(centre[0]), float(centre[1]), yaw, speed=v))
    return frames


def _stop_line(town, lines, index):
    seg = lines.segment_m[index]
    shape = town.lanes[str(lines.lane_ids[index])].shape_m
    d = shape[-1] - shape[-2]
    return seg.mean(axis=0), d / np.linalg.norm(d)


def test_crossing_a_stop_line_on_red_is_an_infraction_and_on_green_not(grid_town):
    lines = grid_town.signal_stop_lines
    i = 0
    lane = grid_town.lanes[str(lines.lane_ids[i])]
    edges = (lane.edge_id, grid_town.lanes[str(lines.to_lane_ids[i])].edge_id)
    context = RouteContext("t", grid_town, edges, build_route_path(grid_town, edges))
    mid, direction = _stop_line(grid_town, lines, i)
    links = np.flatnonzero(lines.lane_ids == lines.lane_ids[i])

    def drive(state):
        signals = SignalLinks(lines.tls_ids[links], lines.link_index[links].astype(np.int32),
                              np.full(len(links), state, np.uint8))  # fmt: skip
        frames = _approach(mid, direction, [-6.0, -3.0, -0.5, 1.5, 4.0], [6.0] * 5)
        return run(RedLights(context), [Frame(**{**f.__dict__, "signals": signals}) for f in frames])

    red = drive(SignalState.RED)
    assert [e.kind for e in red] == [K.RED_LIGHT] and red[0].other_id == lines.tls_ids[i]
    assert drive(SignalState.GREEN_PRIORITY) == []
    assert drive(SignalState.YELLOW) == []


def test_stop_sign_skipped_is_an_infraction_and_stop_made_is_not(grid_town, grid_context):
    lines = grid_town.stop_sign_lines
    mid, direction = _stop_line(grid_town, lines, 0)
    rolling = _approach(mid, direction, [-8.0, -5.0, -2.0, 0.5, 3.0], [4.0, 3.0, 1.0, 1.0, 2.0])
    events = run(StopSigns(grid_context), rolling)
    assert [e.kind for e in events] == [K.STOP_SIGN]
    stopping = _approach(mid, direction, [-8.0, -4.0, -1.5, -1.5, 0.5, 3.0], [4.0, 2.0, 0.0, 0.0, 1.0, 2.0])
    assert run(StopSigns(grid_context), stopping) == []
    stopped_too_early = _approach(mid, direction, [-12.0, -12.0, -4.0, 0.5], [0.0, 0.0, 3.0, 3.0])
    assert [e.kind for e in run(StopSigns(grid_context), stopped_too_early)] == [K.STOP_SIGN]


def test_standing_180_s_blocks_the_route_and_179_s_does_not(grid_context):
    still = [make_frame(float(t), 0.0, 0.0, 0.0, speed=0.0) for t in range(181)]
    events = run(Blocked(grid_context), still)
    assert [(e.kind, e.time_s) for e in events] == [(K.VEHICLE_BLOCKED, 180.0)]
    assert run(Blocked(grid_context), still[:180]) == []
    moving_once = still[:100] + [make_frame(100.0, 0.0, 0.0, 0.0, speed=0.5)] + still[101:]
    assert run(Blocked(grid_context), moving_once) == []


def test_31_m_off_route_is_a_deviation_and_29_m_is_not(grid_context):
    assert [e.kind for e in run(RouteDeviation(grid_context), [make_frame(0.0, 0, 0, 0, lateral=31.0)])] == [
        K.ROUTE_DEVIATION
    ]
    assert run(RouteDeviation(grid_context), [make_frame(0.0, 0, 0, 0, lateral=-29.0)]) == []


def test_route_times_out_after_its_budget(grid_context):
    budget = route_budget_s(grid_context.route_length_m)
    assert budget == pytest.approx(grid_context.route_length_m * 0.5 + 60.0)
    frames = [make_frame(t, 0, 0, 0) for t in (0.0, budget - 0.1, budget)]
    assert [(e.kind, e.time_s) for e in run(RouteTimeout(grid_context), frames)] == [(K.ROUTE_TIMEOUT, budget)]


def test_outside_route_lanes_share_of_completed_distance(grid_context, grid_town):
    path = grid_context.path
    frames = []
    for i, s in enumerate(np.arange(0.0, 80.0, 1.0)):
        p = path.point_at(path.start_m + s)
        q = path.point_at(path.start_m + s + 1.0)
        yaw = math.atan2(q[1] - p[1], q[0] - p[0])
        shift = 6.0 if s >= 40.0 else 0.0  # the second half 6 m to the right: over the sidewalk
        x, y = p[0] + shift * math.sin(yaw), p[1] - shift * math.cos(yaw)
        frames.append(make_frame(i * 0.1, float(x), float(y), yaw, progress=float(s)))
    events = run(OutsideRouteLanes(grid_context), frames)
    assert [e.kind for e in events] == [K.OUTSIDE_ROUTE_LANES]
    assert events[0].percentage == pytest.approx(100.0 * 40 / 79, abs=1.5)
    message = events[0].leaderboard_message()
    assert float(message.split(" ")[8]) == pytest.approx(events[0].distance_m, abs=1e-3)  # what LB tools parse
    on_lane = [make_frame(f.time_s, *path.point_at(path.start_m + f.route.distance_along_m), f.ego.yaw_rad,
                          progress=f.route.distance_along_m) for f in frames[:40]]  # fmt: skip
    assert run(OutsideRouteLanes(grid_context), on_lane) == []
    wrong_way = [make_frame(f.time_s, f.ego.x_m, f.ego.y_m, f.ego.yaw_rad + math.pi,
                            progress=f.route.distance_along_m) for f in on_lane[5:30]]  # fmt: skip
    assert run(OutsideRouteLanes(grid_context), wrong_way)[0].percentage == pytest.approx(100.0)


def test_much_slower_than_traffic_is_a_minimum_speed_infraction(grid_context):
    length = grid_context.route_length_m
    frames = []
    for i in range(200):
        s = length * i / 199
        traffic = make_actors(
            ["v1", "v2", "b1"],
            [ActorClass.CAR, ActorClass.CAR, ActorClass.BICYCLE],
            [[10, 0, 0.1], [-10, 3, 3.0], [5, 2, 0.0]],
            speeds=[10.0, 30.0, 4.0],
        )  # fmt: skip  (v2 drives the other way; b1 is a bicycle)
        frames.append(make_frame(i * 1.0, 0, 0, 0, speed=5.0, progress=s, actors=traffic, length=length))
    events = run(MinimumSpeed(grid_context), frames)
    assert [e.kind for e in events] == [K.MIN_SPEED] * 4
    assert all(e.percentage == pytest.approx(25.0) for e in events)  # every motor vehicle, whatever its heading
    flow = dataclasses.replace(grid_context, min_speed_reference="flow")
    flow_pcts = [e.percentage for e in run(MinimumSpeed(flow), frames)]
    assert flow_pcts == pytest.approx([100 * 5 / 7] * 4, abs=0.01)  # v1 and b1
    as_fast = [Frame(**{**f.__dict__, "ego": EgoState(**{**f.ego.__dict__, "speed_mps": 20.0})}) for f in frames]
    assert run(MinimumSpeed(grid_context), as_fast) == []
    with pytest.raises(PribootError, match="minimum-speed reference 'crowd'"):
        dataclasses.replace(grid_context, min_speed_reference="crowd")


def test_minimum_speed_agrees_with_the_leaderboards_rule_on_a_constructed_drive(grid_context):
    path = grid_context.path
    length = path.length_m
    route_xy = np.array([path.point_at(path.start_m + s) for s in np.arange(0.0, length, 1.0)] +
                        [path.point_at(path.start_m + length)])  # fmt: skip
    rng = np.random.default_rng(3)
    frames, ego_xy, ego_speed, traffic = [], [], [], []
    s, t = 0.0, 0.0
    while s < 0.97 * length:
        # cruise, a 40 s wait at the first third (the cross traffic still moves), then a crawl
        waiting = 0.33 * length <= s and 60.0 <= t < 100.0
        speed = 0.0 if waiting else (2.0 if s > 0.6 * length else 8.0)
        n = int(rng.integers(0, 5))  # sometimes no vehicle in view
        headings = rng.uniform(-math.pi, math.pi, n)
        speeds = np.where(rng.random(n) < 0.3, 0.0, rng.uniform(2.0, 12.0, n))  # some standing
        classes = [ActorClass.CAR] * n
        x, y = path.point_at(path.start_m + s)
        poses = np.stack([np.full(n, x + 15.0), np.full(n, y), headings], axis=1)
        frames.append(make_frame(t, float(x), float(y), 0.0, speed=speed, progress=s, length=length,
                                 actors=make_actors([f"v{i}" for i in range(n)], classes, poses, speeds)))  # fmt: skip
        ego_xy.append(np.array([x, y]))
        ego_speed.append(speed)
        traffic.append(speeds)
        s, t = s + speed * 0.1, t + 0.1  # priboot's 10 Hz; under 2 waypoints a tick, as the leaderboard's 20 Hz
    ours = [e.percentage for e in run(MinimumSpeed(grid_context), frames)]
    theirs = [p for p in leaderboard_min_speed_pcts(route_xy, ego_xy, ego_speed, traffic) if p < 100.0]
    assert len(ours) == len(theirs) >= 2
    assert ours == pytest.approx(theirs, abs=1.0)  # the checkpoints' ends differ by under a waypoint


def test_holding_an_emergency_vehicle_behind_for_15_s_fails_to_yield(grid_context):
    def frames(behind_m, seconds):
        ev = make_actors(["ev1"], [ActorClass.EMERGENCY], [[-behind_m, 0.2, 0.0]], blue=[True])
        return [make_frame(t * 0.5, 0, 0, 0, actors=ev) for t in range(int(seconds * 2) + 1)]

    events = run(EmergencyVehicleYield(grid_context), frames(8.0, 20))
    assert [(e.kind, e.other_id) for e in events] == [(K.YIELD_EMERGENCY_VEHICLE, "ev1")]
    assert run(EmergencyVehicleYield(grid_context), frames(8.0, 14)) == []
    assert run(EmergencyVehicleYield(grid_context), frames(40.0, 20)) == []  # too far back to be held


def test_an_emergency_vehicle_held_behind_through_a_turn_is_still_behind(grid_context):
    """It follows the ego's trail round a tight bend: beside the ego's axis, but in its lane."""
    radius_m, speed_mps, behind_m = 12.0, 3.0, 10.0

    def pose(arc_m):  # on a circle about the origin, driving anticlockwise
        a = arc_m / radius_m
        return radius_m * math.cos(a), radius_m * math.sin(a), a + math.pi / 2

    frames = []
    for k in range(41):
        t = k * 0.5
        x, y, yaw = pose(speed_mps * t)
        ev = make_actors(["ev1"], [ActorClass.EMERGENCY], [list(pose(speed_mps * t - behind_m))], blue=[True])
        frames.append(make_frame(t, x, y, yaw, actors=ev))
    events = run(EmergencyVehicleYield(grid_context), frames)
    assert [(e.kind, e.other_id) for e in events] == [(K.YIELD_EMERGENCY_VEHICLE, "ev1")]


def test_monitor_completes_at_99_percent_within_10_m_and_ends_on_route_end_events(grid_town, grid_routes):
    route = grid_routes[0]
    path = build_route_path(grid_town, route.edges, route.start_offset_m)
    length = path.length_m

    def frame_at(t, s, lateral=0.0):
        x, y = path.point_at(path.start_m + s)
        return make_frame(t, float(x), float(y), 0.0, progress=s, lateral=lateral, length=length)

    monitor = RouteMonitor(grid_town, path, route.id, route.edges)
    monitor.update(frame_at(0.0, 0.0))
    assert length < 1000.0  # so 99 % of it lies within 10 m of the end
    monitor.update(frame_at(1.0, 0.985 * length))
    assert not monitor.ended
    monitor.update(frame_at(2.0, 0.995 * length))
    outcome = monitor.finish()
    assert monitor.ended and outcome.completed and outcome.completion_pct == 100.0
    deviating = RouteMonitor(grid_town, path, route.id, route.edges)
    deviating.update(frame_at(0.0, 0.0))
    deviating.update(frame_at(1.0, 100.0, lateral=35.0))
    outcome = deviating.finish()
    assert deviating.ended and not outcome.completed and outcome.end is K.ROUTE_DEVIATION
    assert outcome.completion_pct == pytest.approx(100.0 * 100.0 / length)


# ---- real drives -----------------------------------------------------------------------
@pytest.mark.slow
def test_baselines_behave_idle_blocks_blind_breaks_rules_autopilot_drives_well(grid_town):
    from metrics.results import score_outcome
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import sample_routes
    from priboot.sim.runner import drive_route

    routes = sample_routes(grid_town, 3, min_length_m=400.0, seed=0, density="regular")
    idle = drive_route(grid_town, routes[0], make_agent("idle"))
    assert idle.outcome.end is K.VEHICLE_BLOCKED and idle.completion_pct < 2.0
    assert idle.duration_s == pytest.approx(180.0, abs=1.0)

    blind_kinds = set()
    for route in routes:
        blind = drive_route(grid_town, route, make_agent("blind"))
        blind_kinds |= {e.kind for e in blind.outcome.events}
    assert {K.RED_LIGHT, K.STOP_SIGN, K.COLLISION_VEHICLE} <= blind_kinds

    auto = drive_route(grid_town, routes[0], make_agent("autopilot"))
    scored = score_outcome(auto.outcome, LB2, 1.0)
    assert auto.finished
    bad = {K.COLLISION_PEDESTRIAN, K.COLLISION_VEHICLE, K.COLLISION_LAYOUT, K.RED_LIGHT, K.STOP_SIGN}
    assert not bad & {e.kind for e in auto.outcome.events}
    assert scored.score.driving_score > 85.0


def test_live_and_replayed_scoring_of_one_drive_agree_exactly(tmp_path, grid_town, grid_routes):
    from logs.mcap_log import LogMetadata, LogWriter
    from metrics.replay import score_log
    from metrics.results import score_outcome
    from priboot import __version__
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import route_to_dict
    from priboot.sim.runner import drive_route

    route = grid_routes[1]
    meta = LogMetadata(grid_town.name, grid_town.network_hash, route_to_dict(route), route.density, route.seed, 0.1,
                       "blind", __version__, source="closed-loop")  # fmt: skip
    with LogWriter(tmp_path / "drive.mcap", meta) as writer:
        live = drive_route(grid_town, route, make_agent("blind"), on_frame=writer.write)
    assert live.outcome.events, "the blind agent should give the detectors something to find"
    for rules in ("lb2", "lb21"):
        live_scored = score_outcome(live.outcome, rule_set(rules), 1.0)
        replayed = score_log(tmp_path / "drive.mcap", rule_set(rules), 1.0, {"grid": grid_town})
        assert [e.to_dict() for e in replayed.outcome.events] == [e.to_dict() for e in live.outcome.events]
        assert replayed.outcome.completion_pct == live.outcome.completion_pct
        assert replayed.score == live_scored.score
