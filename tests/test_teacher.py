"""The teacher above SUMO's driver: creeping to the conflict point at a closed link, forecasting
crossing vehicles along their own lanes, and the lateral controller's curvature feed-forward."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from priboot.expert.foe_forecast import first_meeting_s, forecast_times_s
from priboot.expert.labels import CREEP_MAX_M, STOP_LINE_MARGIN_M, YIELD_STOP_BACK_M, creep_wait_m
from priboot.sim.world import JunctionFoe, NextLink


def test_creeping_waits_short_of_the_nearest_conflict_never_before_the_entry():
    assert creep_wait_m(4.0, []) == pytest.approx(4.0 - STOP_LINE_MARGIN_M)  # no known foe: at the entry
    assert creep_wait_m(4.0, [13.0, 9.5]) == pytest.approx(9.5 - YIELD_STOP_BACK_M)  # short of the first conflict
    assert creep_wait_m(4.0, [4.2]) == pytest.approx(4.0 - STOP_LINE_MARGIN_M)  # the conflict at the entry
    assert creep_wait_m(4.0, [40.0]) == pytest.approx(4.0 + CREEP_MAX_M)  # no deeper than CREEP_MAX_M


def _arc(centre, radius, start_rad, end_rad, n=40):
    a = np.linspace(start_rad, end_rad, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def _ego_along_x(speed_mps, start_x_m=0.0):
    t = forecast_times_s()
    centre = np.stack([start_x_m + speed_mps * t, np.zeros_like(t)], axis=1)
    return centre, np.zeros_like(t)


def test_a_foe_on_a_curved_junction_lane_meets_the_ego_where_its_heading_alone_would_not():
    # The ego drives east along y = 0 at 8 m/s. The foe drives west along y = 12 and its lane then
    # bends left through the junction, crossing the ego's line at x = 22 (a quarter circle).
    straight_in = np.array([[40.0, 12.0], [22.0 + 12.0, 12.0]])
    bend = _arc((34.0, 0.0), 12.0, math.pi / 2, math.pi)  # from (34, 12) to (22, 0)
    lane = np.vstack([straight_in, bend[1:], [[22.0, -20.0]]])
    ego_centre, ego_heading = _ego_along_x(8.0)
    times = forecast_times_s()
    extent = (4.6, 1.9)  # the foe reaches the ego's line after 6 + 18.8 m, at 2.5 s; the ego at 2.75 s
    assert first_meeting_s(ego_centre, ego_heading, extent, lane, 10.0, extent, times) is not None
    along_heading = np.array([[40.0, 12.0], [-40.0, 12.0]])  # what a straight-line forecast assumes
    assert first_meeting_s(ego_centre, ego_heading, extent, along_heading, 10.0, extent, times) is None
    # the same lane, the foe far enough back that the ego is long through when it gets there
    late = np.vstack([[[120.0, 12.0]], lane])
    assert first_meeting_s(ego_centre, ego_heading, extent, late, 10.0, extent, times) is None


@pytest.fixture()
def grid_world(grid_town, grid_routes):
    from priboot.sim.routes import Route
    from priboot.sim.world import EgoDriver, World

    route = Route(**{**grid_routes[0].__dict__, "density": "empty"})
    with World(grid_town, route, EgoDriver.EXTERNAL) as world:
        yield world


def _on_route(frame, path, s_m, speed):
    p, q = path.point_at(path.start_m + s_m), path.point_at(path.start_m + s_m + 1.0)
    ego = replace(frame.ego, x_m=float(p[0]), y_m=float(p[1]), yaw_rad=math.atan2(q[1] - p[1], q[0] - p[0]),
                  speed_mps=speed)  # fmt: skip
    return replace(frame, ego=ego, route=replace(frame.route, distance_along_m=s_m, lateral_offset_m=0.0))


def _curving_onto(path, s_m, side_m=12.0):
    """A lane that runs against the route side_m to its left, then bends across it at progress s_m."""
    p = path.point_at(path.start_m + s_m)
    q = path.point_at(path.start_m + s_m + 1.0)
    forward = (q - p) / np.hypot(*(q - p))
    left = np.array([-forward[1], forward[0]])
    a = np.linspace(0.0, 0.5 * math.pi, 30)  # a left turn from the far lane, ending at the route's point
    centre = p + side_m * forward
    bend = np.stack([centre + side_m * (math.cos(x) * left - math.sin(x) * forward) for x in a])
    start = centre + side_m * left + 20.0 * forward
    return np.vstack([start, bend, p - 20.0 * left]), side_m * 0.5 * math.pi + 20.0


def test_the_labeller_yields_to_a_foe_whose_own_lane_curves_across_its_path(grid_world, grid_town):
    from priboot.expert.labels import PLAN_HORIZON_S, DriverModelLabeller

    world, path = grid_world, grid_world.path
    s, front = 20.0, 22.3
    frame = _on_route(world.frame(), path, s, 8.0)
    lane, to_conflict_m = _curving_onto(path, front + 20.0)  # 20 m ahead of the front bumper
    foe_speed = to_conflict_m / 2.3  # it gets there with the ego, about 2.3 s from now
    foe = JunctionFoe("foe", 20.0, 26.0, to_conflict_m, to_conflict_m + 4.0, True, False, foe_speed, 4.6)
    world.junction_foes = lambda distance_m: [foe]
    world.next_link = lambda: None
    heading = (lane[1] - lane[0]) / np.hypot(*(lane[1] - lane[0]))
    straight = np.array([lane[0], lane[0] + 60.0 * heading])  # where its heading alone would take it

    def wait_m(foe_lane, **switches):
        world.lanes_ahead_m = lambda vehicle_id: foe_lane
        labeller = DriverModelLabeller(world, grid_town, path, **switches)
        times, _, distances = labeller._roll(8.0, labeller._limits_ahead(s), None, [], PLAN_HORIZON_S)
        return labeller._yield_distance(frame, front, (times, distances))

    assert wait_m(straight) is None  # along its heading it never reaches the ego's path: go
    assert wait_m(lane) == pytest.approx(20.0 - YIELD_STOP_BACK_M)  # along its own lane it does: wait short
    assert wait_m(straight, forecast_foes=False) is not None  # the fixed margin alone yields to both


def test_a_closed_minor_link_is_crept_up_to_short_of_the_conflict(grid_world, grid_town):
    from priboot.expert.labels import DriverModelLabeller

    world, path = grid_world, grid_world.path
    entry_s, exit_s = path.junctions_progress[0]
    s = entry_s - 2.3 - 10.0  # the front bumper 10 m before the junction
    frame = _on_route(world.frame(), path, s, 0.0)
    labeller = DriverModelLabeller(world, grid_town, path)
    link = NextLink(next(iter(labeller._route_internal_lanes)), "m", False, True)
    inside = min(exit_s - entry_s, 6.0)
    foe = JunctionFoe("foe", 10.0 + inside, 10.0 + inside + 3.0, 15.0, 20.0, True, False, 8.0, 4.6)
    world.junction_foes = lambda distance_m: [foe]
    world.next_link = lambda: replace(link, internal_lane_id=sorted(labeller._route_internal_lanes)[0])
    labeller._route_internal_lanes = frozenset([world.next_link().internal_lane_id])
    assert labeller._gate_distance(frame, s + 2.3) == pytest.approx(10.0 + inside - YIELD_STOP_BACK_M)
    holding = DriverModelLabeller(world, grid_town, path, creep=False)
    holding._route_internal_lanes = labeller._route_internal_lanes
    assert holding._gate_distance(frame, s + 2.3) == pytest.approx(10.0 - STOP_LINE_MARGIN_M)


def test_fillet_curve_limits_keep_a_coarse_bends_radius_and_slow_for_a_sharp_kink():
    from types import SimpleNamespace

    from priboot.expert.labels import LATERAL_ACCEL_MPS2, curve_speed_limits

    def path_of(points):
        points = np.asarray(points, float)
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
        return SimpleNamespace(polyline_m=points, arc_m=arc)

    a = np.radians(np.arange(0.0, 91.0, 15.0))  # a 40 m radius quarter circle in 10.5 m chords
    coarse = path_of(np.stack([40.0 * np.sin(a), 40.0 * (1 - np.cos(a))], axis=1))
    wide = curve_speed_limits(coarse, fillet=True)[1:-1]
    assert np.allclose(wide, math.sqrt(LATERAL_ACCEL_MPS2 * 40.0), rtol=0.05)  # its own radius
    assert curve_speed_limits(coarse, fillet=False)[1:-1].max() < 0.8 * wide.min()  # the window's is tighter
    kink = path_of([[0.0, 0.0], [50.0, 0.0], [50.0 + 50.0 * math.cos(1.0), 50.0 * math.sin(1.0)]])  # 57 deg
    assert curve_speed_limits(kink, fillet=True)[1] < 6.0  # as tight as a 1 m cut inside the corner allows


def test_a_vehicle_turning_into_the_road_ahead_is_forecast_though_sumo_lists_no_foe(grid_world, grid_town):
    from logs.frame import ActorClass, Actors
    from priboot.expert.labels import MEETING_BACK_M, PLAN_HORIZON_S, DriverModelLabeller

    world, path = grid_world, grid_world.path
    s, front = 20.0, 22.3
    lane, to_conflict_m = _curving_onto(path, front + 20.0, side_m=8.0)
    lane, to_conflict_m = lane[1:], to_conflict_m - 20.0  # in the junction already, on its bend
    speed = to_conflict_m / 2.3
    heading = (lane[1] - lane[0]) / np.hypot(*(lane[1] - lane[0]))
    car = Actors(np.array(["v"]), np.array([ActorClass.CAR], np.uint8),
                 np.array([[*(lane[0] - 2.3 * heading), math.atan2(heading[1], heading[0])]]),
                 np.array([speed * heading]), np.array([[4.6, 1.8]]), np.array([False]))  # fmt: skip
    frame = replace(_on_route(world.frame(), path, s, 8.0), actors=car)
    world.junction_foes = lambda distance_m: []  # already on its junction lane: no longer SUMO's foe
    world.lanes_ahead_m = lambda vehicle_id: lane

    def stop_m(**switches):
        labeller = DriverModelLabeller(world, grid_town, path, **switches)
        times, _, distances = labeller._roll(8.0, labeller._limits_ahead(s), None, [], PLAN_HORIZON_S)
        return labeller._traffic_meeting(frame, front, (times, distances))

    stop = stop_m(forecast_traffic=True)
    assert stop is not None and 0.0 < stop < 20.0 - MEETING_BACK_M + 3.0  # short of where they would meet
    world.lanes_ahead_m = lambda vehicle_id: np.array([lane[0], lane[0] + 60.0 * heading])
    assert stop_m(forecast_traffic=True) is None  # driving straight on, it never reaches the ego's road


def test_a_stop_link_without_foes_does_not_hold_the_ego_once_it_has_halted(grid_world, grid_town):
    from priboot.expert.labels import DriverModelLabeller

    world, path = grid_world, grid_world.path
    entry_s, _ = path.junctions_progress[0]
    s = entry_s - 2.3 - 1.0  # halted 1 m before the junction
    frame = _on_route(world.frame(), path, s, 0.0)
    labeller = DriverModelLabeller(world, grid_town, path)
    lane = sorted(labeller._route_internal_lanes)[0]
    world.junction_foes = lambda distance_m: []
    world.next_link = lambda: NextLink(lane, "s", False, False)  # SUMO keeps it closed for its own bookkeeping
    assert labeller._gate_distance(frame, s + 2.3) is None
    world.next_link = lambda: NextLink(lane, "s", False, True)  # a foe is coming: wait
    assert labeller._gate_distance(frame, s + 2.3) == pytest.approx(1.0 - STOP_LINE_MARGIN_M)


def test_a_label_says_which_rare_moment_it_is_made_at_and_rounds_weigh_those_up():
    import numpy as np

    from priboot.expert.bootstrap import moment_shares, sample_moment
    from priboot.expert.labels import _moment

    assert _moment(None, None, [], None, 10.0) == ""
    assert _moment(12.0, None, [], None, 10.0) == "stop"
    assert _moment(3.0, None, [], None, 0.0) == ""  # standing at it
    assert _moment(45.0, None, [], None, 10.0) == ""  # a stop far ahead is plain driving yet
    leader = (15.0, 4.0)
    assert _moment(None, leader, [leader], None, 10.0) == "leader"  # slower, closing
    assert _moment(None, (15.0, 10.0), [(15.0, 10.0)], None, 10.0) == ""  # keeping pace
    assert _moment(None, leader, [leader, (8.0, 0.0)], None, 10.0) == "pedestrian"
    flat = np.zeros(10, np.float32)
    assert sample_moment("stop", False, 6.0, 4.0, flat) == "stop"  # approaching it
    assert sample_moment("stop", True, 0.0, 0.0, flat) == ""  # standing at it, as the teacher would
    assert sample_moment("", True, 0.0, 3.0, flat) == "start"  # the teacher says go (a detour to begin)
    assert sample_moment("", False, 8.0, 5.0, flat) == "brake"
    assert sample_moment("", True, 5.0, 5.0, np.full(10, 1.2, np.float32)) == "detour"
    assert sample_moment("", True, 5.0, 5.0, flat) == "scenario" and sample_moment("", False, 5.0, 5.0, flat) == ""
    weights = np.array([1.0, 1.0, 4.0, 4.0], np.float32)
    shares = moment_shares(["", "", "stop", "scenario"], weights)
    assert shares["plain"] == {"samples": 0.5, "weight": 0.2} and shares["stop"]["weight"] == 0.4
