"""Privileged labels for bootstrapping: what the human-style driver (SUMO's Krauss model, the
driver of the logs) would do in a state the expert reached.

Computed from privileged state, never from the scorer:
- the desired speed: the route's speed limit there;
- the free plan: that speed profile rolled forward PLAN_HORIZON_S (accelerating, slowing for
  lower limits and bends, stopping at stop lines), which says when the ego would reach a point;
  a bend's speed keeps the lateral acceleration within LATERAL_ACCEL_MPS2 over the radius of
  the widest arc that rounds each route vertex (curve_speed_limits);
- vehicles: the nearest vehicle whose footprint reaches into the route's corridor ahead (within
  CORRIDOR_M + half its width of the route centre line, or of the line the ego drives now),
  followed with SUMO's follow speed for the gap (bumper to bumper minus MIN_GAP_M) and its speed
  along the route;
- junctions: SUMO's own right of way (the junction model's link foes with their approaching
  vehicles). The ego yields to a foe it must give way to where the foe's footprint, forecast
  along its own lanes through the junction (priboot.expert.foe_forecast, PDM-Lite's way), would
  meet the ego's on its free plan (YIELD_MARGIN_S ahead of the foe's arrival where its lanes
  are unknown); it waits creeping up to short of the conflict (at most CREEP_MAX_M into the
  junction), as at a minor link SUMO's junction model holds closed. A foe that must give way
  but can no longer stop before the conflict is yielded to as well;
- every other moving vehicle within TRAFFIC_FORECAST_RADIUS_M, off the ego's lane, is forecast
  along its own lanes too: where it would meet the ego's plan (a car already turning into the
  road, no longer SUMO's junction foe), the ego stops MEETING_BACK_M short of the meeting;
- pedestrians: forecast at their velocity PEDESTRIAN_FORECAST_S ahead; one in the ego's lane
  (within PEDESTRIAN_CORRIDOR_M of the centre line) is an obstacle; one about to step into it is
  an obstacle at that point unless the free plan passes it PEDESTRIAN_PASS_MARGIN_S earlier.
  A pedestrian walking along the sidewalk never enters the corridor and is passed at speed;
- signals: the stop line of the route's movement ahead, when its light is red or red-yellow,
  or yellow with room to stop; SUMO's stop speed for the distance to it;
- stop signs: the stop line of a stop-controlled approach ahead, until the ego has stood at it
  for STOP_SIGN_WAIT_S (then the junction's right of way decides when it goes).
The speed is rolled forward LABEL_HORIZON_S at the world's step with those functions (the
obstacle moving at its speed), which gives the speed profile (the speeds at SPEED_PROFILE_TIMES_S
ahead; the target speed is the one 1 s ahead), as the logs' samples record it. The path
label is the one the logs' samples get (priboot.expert.path): the ego's lateral offset from the
route's centre line faded out, so the label steers back to the route.
"""

from __future__ import annotations

import math

import numpy as np

from logs.frame import ActorClass, Frame, SignalState
from priboot.expert.detour import WAIT_BACK_M, Detour, find_detour, line_blocked, way_is_clear
from priboot.expert.foe_forecast import first_meeting_s, forecast_times_s
from priboot.expert.make_way import make_way
from priboot.expert.path import ROUTE_DISTANCES_M, recovery_offsets
from priboot.expert.samples import (
    NO_STOP_M,
    SPEED_PROFILE_TIMES_S,
    STANDING_MPS,
    STOP_LABEL_MOVING_MPS,
    STOP_RANGE_M,
)
from priboot.map.geometry import project_onto_polyline
from priboot.map.route_path import RoutePath, route_movements
from priboot.map.town import StopLines, Town
from priboot.sim.world import JunctionFoe, World

CORRIDOR_M = 1.3  # half the ego's width (0.95 m) and a margin: a vehicle's box this near is in the way
BOX_STATIONS = 5
# within the ego's lane only (of the route's line or the line the ego drives now): a pedestrian
# on the sidewalk beside a 3.2 m lane walks 1.7+ m off its centre line (on the grid towns,
# 2.2 m stopped the ego for people walking by)
PEDESTRIAN_CORRIDOR_M = 1.6
PEDESTRIAN_FORECAST_S = 3.0
PEDESTRIAN_PASS_MARGIN_S = 1.5
FORECAST_STEP_S = 0.25
YIELD_LOOK_AHEAD_M = 50.0
YIELD_MARGIN_S = 1.5
YIELD_STOP_BACK_M = 1.0  # where the ego waits, short of a conflict inside a junction
# At a closed link the ego creeps into the junction up to short of the conflict with the foe it
# waits for (SUMO's drivers wait at the junction's internal stop, a left turner mid-junction), no
# more than this past the entry.
CREEP_MAX_M = 12.0
# Every moving vehicle within this radius (not only SUMO's junction foes) is forecast along its
# own lanes; where it would meet the ego's plan, the ego stops MEETING_BACK_M short of it.
FORECAST_TRAFFIC = True
TRAFFIC_FORECAST_RADIUS_M = 35.0
MEETING_BACK_M = 2.0
FOE_DECEL_MPS2 = 4.5  # a foe that cannot stop before the conflict at this deceleration will not
PLAN_HORIZON_S = 5.0
# Through bends at most LATERAL_ACCEL_MPS2: the curvature at a vertex is the route's heading
# change over CURVE_WINDOW_M around it, so a kink (a lane shape's corner, a junction lane
# joining its edge at an angle) is rounded over that length rather than taken at the limit
# (on the arterial town a 56-degree kink at 12.7 m/s threw the car over the kerb). 5 m/s^2 needs
# the rollout steering: with pure pursuit it brought the layout collisions back, with the
# rollout the labeller gained +0.94 +- 0.60 DS on the validation suite (BENCHMARKS.md, issue 45).
LATERAL_ACCEL_MPS2 = 5.0
CURVE_WINDOW_M = 4.0
CURVE_FILLET = True  # the fillet curvature (curve_speed_limits); the 4 m window alone: False
CORNER_CUT_M = 1.0  # how far inside a corner's vertex a car may pass (a 3.2 m lane, a 1.9 m car, the junction)
# SUMO's gate: at the next junction, a link its junction model does not open for the ego (foes
# approaching with the right of way) holds the ego at the entry, within GATE_LOOK_AHEAD_M and
# when it can still stop there; after GATE_PATIENCE_S standing at a closed gate the ego goes
# when the junction foes and the corridor let it (SUMO's drivers grow impatient too).
GATE_LOOK_AHEAD_M = 40.0
# links where the ego gives way (permissive green, minor, equal, stop, all-way stop); lights are
# the signal stop lines' business
YIELDING_LINK_STATES = frozenset("gm=sw")
STOP_LINK_STATES = frozenset("sw")
OPEN_FREE_STOPS = True  # a stop link without foes opens once the ego has halted (_gate_distance)
GATE_PATIENCE_S = 15.0
# Do not block the box: a stop the ego would make inside a junction it has not entered yet, or
# within EXIT_CLEARANCE_M beyond its exit (the crossing there), is made at the entry instead.
EXIT_CLEARANCE_M = 6.0
SLOW_LEADER_MPS = 1.0
LOOK_AHEAD_M = 60.0
MIN_GAP_M = 2.5  # SUMO's default minGap, the ego's vType's
LEADER_DECEL_MPS2 = 4.5
YELLOW_DECEL_MPS2 = 4.5  # stop on yellow when this deceleration suffices
STOP_SIGN_WAIT_S = 0.2  # SUMO's drivers halt for about a step
STOP_LINE_MARGIN_M = 0.3
# SUMO's drivers approach a movement that must yield (left turns here: permissive green or a
# minor link) slowly enough to stop for foes; the label enters such junctions at this speed.
YIELD_DIRECTIONS = frozenset({"l", "L"})
YIELD_APPROACH_MPS = 5.0
LABEL_HORIZON_S = 2.0
_RED = {SignalState.RED, SignalState.RED_YELLOW}


class DriverModelLabeller:
    def __init__(
        self,
        world: World,
        town: Town,
        path: RoutePath,
        creep: bool = True,
        forecast_foes: bool = True,
        forecast_traffic: bool = FORECAST_TRAFFIC,
        open_free_stops: bool = OPEN_FREE_STOPS,
        pass_obstacles: bool = True,
    ) -> None:
        self.world, self.town, self.path = world, town, path
        # switches, to measure each alone
        self.creep, self.forecast_foes, self.forecast_traffic = creep, forecast_foes, forecast_traffic
        self.open_free_stops, self.pass_obstacles = open_free_stops, pass_obstacles
        self._detour: Detour | None = None
        self._making_way: Detour | None = None
        self._foes_step: int | None = None
        self._foes: list[JunctionFoe] = []
        self.dt = world.config.step_length_s
        self.accel = world.profile.accel_mps2
        self.decel = world.profile.decel_mps2
        edges, movements = route_movements(town, path)
        self._signal_rows, self._signal_progress_m = self._route_lines(town.signal_stop_lines, movements)
        stop_lines = town.stop_sign_lines
        on_route = [i for i, ln in enumerate(stop_lines.lane_ids.tolist()) if town.lanes[ln].edge_id in edges]
        self._stop_progress_m = self._progress_of(stop_lines.segment_m[on_route]) if on_route else np.zeros(0)
        self._stopped_at: dict[int, float] = {}  # stop-sign index -> time the ego stood there since
        self._gate_closed_since: float | None = None
        self._curve_limit_mps = curve_speed_limits(path)
        self._route_internal_lanes = _internal_lanes(town, movements)
        self.moment = ""  # the last label's rare moment (MOMENTS), "" for plain driving
        self.stop_m = math.nan  # the last label's stop point (stop_point_m)

    def _route_lines(self, lines: StopLines, movements: set[tuple[str, str]]) -> tuple[np.ndarray, np.ndarray]:
        rows = [
            i for i, (a, b) in enumerate(zip(lines.lane_ids.tolist(), lines.to_lane_ids.tolist(), strict=True))
            if (self.town.lanes[a].edge_id, self.town.lanes[b].edge_id) in movements
        ]  # fmt: skip
        return np.array(rows, int), (self._progress_of(lines.segment_m[rows]) if rows else np.zeros(0))

    def _progress_of(self, segments: np.ndarray) -> np.ndarray:
        """Progress along the route of each stop line's middle."""
        mids = segments.reshape(-1, 2, 2).mean(axis=1)
        arc, _, _ = project_onto_polyline(mids, self.path.polyline_m)
        return self.path.progress_of_arc(arc)

    def _window(self, s_m: float) -> tuple[int, np.ndarray]:
        """(first vertex index, polyline) of the route from 5 m behind to LOOK_AHEAD_M ahead."""
        lo = self.path.vertex_index(s_m - 5.0)
        hi = self.path.vertex_index(s_m + LOOK_AHEAD_M) + 1
        lo, hi = max(0, lo - 1), min(len(self.path.arc_m), max(hi, lo + 2))
        return lo, self.path.polyline_m[lo:hi]

    def _along(self, points: np.ndarray, s_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(distance ahead of the ego's centre, lateral offset, unit direction of the route there)
        of points projected onto the route window; and the window's segment indices."""
        lo, window = self._window(s_m)
        arc, lateral, seg = project_onto_polyline(points, window)
        ahead = arc + self.path.vertex_progress_m[lo] - s_m
        direction = window[np.minimum(seg + 1, len(window) - 1)] - window[seg]
        direction /= np.maximum(np.hypot(direction[:, 0], direction[:, 1]), 1e-9)[:, None]
        return ahead, lateral, direction, seg

    def _plan_detour(self, frame: Frame, s_m: float) -> tuple[Detour | None, float | None]:
        """(the detour around a broken-down car the ego drives now, if any; where it waits, from
        its front bumper, while the way round is not clear). Once the ego has begun to swing
        out it goes on; before, the way is checked every step (priboot.expert.detour)."""
        obstacles = self.world.stage.held_ids if self.pass_obstacles else set()
        current = self._detour
        if current is not None and (s_m > current.end_m or not current.obstacle_ids <= obstacles):
            current = self._detour = None
        if current is not None and frame.route.lateral_offset_m > 0.5:  # swinging out: committed
            # the ego's middle about abreast of the obstacles' front: a short way back's first
            # metres still clear them (the rear follows the ramp metres behind), and an ego held
            # by a car standing on its line short of the rear's clearing is not held for good
            cleared = s_m > current.front_m - 1.0
            if cleared and current.back_from_m is None and line_blocked(frame, self.path, current):
                current = self._detour = current.cut_back(s_m)
            return current, None
        found = find_detour(frame, self.town, self.path, obstacles, self.world.config.vehicle.width_m)
        if found is None:
            self._detour = None
            return None, None
        if way_is_clear(frame, self.path, found):
            self._detour = found
            return found, None
        self._detour = None
        return None, max(0.0, found.rear_m - WAIT_BACK_M - (s_m + 0.5 * frame.ego.length_m))

    def _leader(self, frame: Frame, s_m: float, detour: Detour | None = None) -> tuple[float, float] | None:
        """(gap m, speed along the route m/s) of the nearest vehicle whose footprint reaches into
        the corridor ahead: any of BOX_STATIONS points along each side of its box within
        CORRIDOR_M of the route's line (or of the line the ego drives now), or its box straddling
        the line, so that the rear of a long vehicle standing across the route counts."""
        actors = frame.actors
        vehicles = np.flatnonzero(actors.actor_class != ActorClass.PEDESTRIAN) if len(actors) else np.zeros(0, int)
        if not len(vehicles):
            return None
        x, y, yaw = actors.pose[vehicles, 0], actors.pose[vehicles, 1], actors.pose[vehicles, 2]
        length, width = actors.extent_m[vehicles, 0], actors.extent_m[vehicles, 1]
        along = np.linspace(-0.5, 0.5, BOX_STATIONS)[None, :] * length[:, None]  # (n, S)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        sides = []
        for side in (-0.5, 0.5):
            across = side * width[:, None]
            sides.append(np.stack([x[:, None] + c * along - s * across, y[:, None] + s * along + c * across], axis=-1))
        points = np.concatenate(sides, axis=1).reshape(-1, 2)  # (n * 2S, 2): right side stations, then left
        ahead, lateral, direction, _ = self._along(points, s_m)
        n, stations = len(vehicles), BOX_STATIONS
        ahead, lateral = ahead.reshape(n, 2, stations), lateral.reshape(n, 2, stations)
        offset = frame.route.lateral_offset_m
        line = 0.0 if detour is None else detour.offset_at(s_m + ahead)  # the detour's line, if one
        passed = np.isin(actors.ids[vehicles], list(detour.obstacle_ids) if detour else [])[:, None, None]
        # a way back cut short heads off the line the ego drives now, away from the oncoming car
        # that stands there waiting for it (SUMO's driver sees the ego in its lane): only the
        # way back's own line counts, or the two would wait for each other for good
        cut_back = detour is not None and detour.back_from_m is not None
        lateral = lateral - line
        near_now = (np.abs(lateral + line - offset) <= CORRIDOR_M) & ~passed & (not cut_back)
        near_line = (np.abs(lateral) <= CORRIDOR_M) | near_now
        straddles = (lateral[:, 0] * lateral[:, 1] <= 0.0)[:, None, :] & (np.abs(lateral) <= 0.5 * width.max() + 1.0)
        touching = (near_line | straddles) & (ahead > 0.0) & (ahead < LOOK_AHEAD_M)
        if not touching.any():
            return None
        nearest = np.where(touching, ahead, np.inf).reshape(n, -1).min(axis=1)
        i = int(np.argmin(nearest))
        direction_i = direction.reshape(n, 2 * stations, 2)[i, int(np.argmin(np.where(touching[i], ahead[i], np.inf)))]
        speed_along = max(0.0, float(actors.velocity_mps[vehicles[i]] @ direction_i))
        return float(nearest[i] - 0.5 * frame.ego.length_m - MIN_GAP_M), speed_along

    def _pedestrians(self, frame: Frame, s_m: float, plan: tuple[np.ndarray, np.ndarray]) -> list[tuple[float, float]]:
        """(gap m, speed along m/s) of pedestrians in the ego's lane ahead or about to step into it
        before the ego has passed."""
        actors = frame.actors
        people = np.flatnonzero(actors.actor_class == ActorClass.PEDESTRIAN) if len(actors) else np.zeros(0, int)
        if not len(people):
            return []
        times = np.arange(0.0, PEDESTRIAN_FORECAST_S + 1e-9, FORECAST_STEP_S)
        forecast = actors.pose[people, None, :2] + actors.velocity_mps[people, None, :] * times[None, :, None]
        ahead, lateral, direction, _ = self._along(forecast.reshape(-1, 2), s_m)
        ahead, lateral = ahead.reshape(len(people), -1), lateral.reshape(len(people), -1)
        front = 0.5 * frame.ego.length_m
        offset = frame.route.lateral_offset_m
        in_lane = (np.abs(lateral) <= PEDESTRIAN_CORRIDOR_M) | (np.abs(lateral - offset) <= PEDESTRIAN_CORRIDOR_M)
        inside = in_lane & (ahead > front - 1.0) & (ahead < LOOK_AHEAD_M)
        obstacles = []
        for row in np.flatnonzero(inside.any(axis=1)).tolist():
            k = int(np.argmax(inside[row]))
            gap = float(ahead[row, k]) - front - MIN_GAP_M
            if k == 0:
                speed_along = max(0.0, float(actors.velocity_mps[people[row]] @ direction[row * len(times)]))
                obstacles.append((gap, speed_along))
            elif _time_to_reach(plan, float(ahead[row, k]) - front) >= times[k] - PEDESTRIAN_PASS_MARGIN_S:
                obstacles.append((gap, 0.0))
        return obstacles

    def _junctions_ahead(self, s_front_m: float) -> list[tuple[float, float]]:
        """(entry, exit) distances from the front bumper of the junctions not yet entered."""
        spans = [(a - s_front_m, b - s_front_m) for a, b in self.path.junctions_progress]
        return [(a, b) for a, b in spans if a >= 0.0]

    def _hold_at_entry(self, s_front_m: float, stop_m: float) -> float:
        """Where to stop for a stop point `stop_m` ahead: at a junction's entry rather than in it."""
        for entry, exit_ in self._junctions_ahead(s_front_m):
            if entry < stop_m <= exit_ + EXIT_CLEARANCE_M:
                return entry
        return stop_m

    def _gate_distance(self, frame: Frame, s_front_m: float) -> float | None:
        """Distance to the next junction's entry when SUMO's junction model holds the ego there."""
        ahead = self._junctions_ahead(s_front_m)
        if not ahead or ahead[0][0] > GATE_LOOK_AHEAD_M:
            self._gate_closed_since = None
            return None
        entry = ahead[0][0]
        link = self.world.next_link()
        if (link is None or link.is_open or link.state not in YIELDING_LINK_STATES
                or link.internal_lane_id not in self._route_internal_lanes):  # fmt: skip
            self._gate_closed_since = None
            return None
        if link.state in STOP_LINK_STATES and not link.has_foe and self.open_free_stops:
            # SUMO keeps a stop link closed until its own driver has halted there; the ego's
            # halt is the stop-sign rule's (_stop_distance). With no foe, that is all it waits for.
            self._gate_closed_since = None
            return None
        speed = max(0.0, frame.ego.speed_mps)
        if speed * speed / (2.0 * self.decel) > entry + 1.0:
            return None  # too late to stop before it: go through
        if speed < 0.1 and entry < 3.0 + CREEP_MAX_M and self._gate_closed_since is None:
            self._gate_closed_since = frame.time_s
        if self._gate_closed_since is not None and frame.time_s - self._gate_closed_since > GATE_PATIENCE_S:
            return None
        if not self.creep:
            return max(0.0, entry - STOP_LINE_MARGIN_M)
        exit_ = ahead[0][1]
        conflicts = [f.ego_distance_m for f in self._junction_foes(frame)
                     if f.ego_must_yield and entry <= f.ego_distance_m <= exit_]  # fmt: skip
        return creep_wait_m(entry, conflicts)

    def _yield_distance(self, frame: Frame, s_front_m: float, plan: tuple[np.ndarray, np.ndarray]) -> float | None:
        """Distance from the front bumper to where the ego waits for a junction foe, if any."""
        best: float | None = None
        length = self.world.config.vehicle.length_m
        forecast: tuple[np.ndarray, np.ndarray] | None = None
        for foe in self._junction_foes(frame):
            if foe.ego_distance_m < 0.0:  # the ego is already in the conflict area: clear it
                continue
            occupying = foe.foe_distance_m <= 0.0 < foe.foe_exit_m + foe.foe_length_m
            if occupying:
                foe_arrives, foe_leaves = 0.0, (foe.foe_exit_m + foe.foe_length_m) / max(foe.foe_speed_mps, 0.5)
            elif foe.foe_speed_mps < 0.3:
                continue  # standing away from the conflict: it is waiting, not coming
            else:
                foe_arrives = foe.foe_distance_m / foe.foe_speed_mps
                foe_leaves = (foe.foe_exit_m + foe.foe_length_m) / foe.foe_speed_mps
            cannot_stop = foe.foe_speed_mps**2 / (2.0 * FOE_DECEL_MPS2) > foe.foe_distance_m - 1.0
            if not (foe.ego_must_yield or occupying or cannot_stop):
                continue
            foe_path = self.world.lanes_ahead_m(foe.foe_id) if self.forecast_foes else None
            if foe_path is not None:
                if forecast is None:
                    forecast = self._ego_forecast(s_front_m - 0.5 * length, plan)
                extent = (foe.foe_length_m, _width_of(frame, foe.foe_id))
                ego_extent = (length, self.world.config.vehicle.width_m)
                times = forecast_times_s()
                if first_meeting_s(*forecast, ego_extent, foe_path, foe.foe_speed_mps, extent, times) is None:
                    continue  # its footprint along its own lanes keeps clear of the ego's plan
            else:
                ego_arrives = _time_to_reach(plan, foe.ego_distance_m)
                ego_clears = _time_to_reach(plan, foe.ego_exit_m + length)
                if foe_arrives >= ego_clears + YIELD_MARGIN_S or foe_leaves <= ego_arrives:
                    continue  # the ego is through first, or the foe is gone before the ego gets there
            wait = self._wait_short_of(s_front_m, foe.ego_distance_m)
            best = wait if best is None else min(best, wait)
        return best

    def _traffic_meeting(self, frame: Frame, s_front_m: float, plan: tuple[np.ndarray, np.ndarray]) -> float | None:
        """Distance from the front bumper to stop at, short of where a nearby vehicle driving its
        own lanes would meet the ego's plan (PDM-Lite's forecast of every vehicle): one already
        turning across or into the ego's road, which SUMO no longer lists as a junction foe.
        Vehicles in the ego's lane (its leader, followers), behind it, standing, or junction foes
        that must give way and can still stop (SUMO stops them) are left to the other rules."""
        actors, ego = frame.actors, frame.ego
        if not len(actors):
            return None
        rel = actors.pose[:, :2] - np.array([ego.x_m, ego.y_m])
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        along, across = rel @ np.array([c, s]), rel @ np.array([-s, c])
        speed = np.hypot(actors.velocity_mps[:, 0], actors.velocity_mps[:, 1])
        heading = np.abs(np.remainder(actors.pose[:, 2] - ego.yaw_rad + np.pi, 2 * np.pi) - np.pi)
        same_lane = (heading < math.radians(30.0)) & (np.abs(across) < 2.0)
        near = (along > -2.0) & (np.hypot(along, across) < TRAFFIC_FORECAST_RADIUS_M)
        candidates = (actors.actor_class != ActorClass.PEDESTRIAN) & (speed > 0.5) & near & ~same_lane
        if not candidates.any():
            return None
        stoppable = {
            f.foe_id for f in self._junction_foes(frame)
            if f.foe_must_yield and f.foe_speed_mps**2 / (2.0 * FOE_DECEL_MPS2) <= f.foe_distance_m - 1.0
        }  # fmt: skip
        length = self.world.config.vehicle.length_m
        ego_extent = (length, self.world.config.vehicle.width_m)
        centres, headings = self._ego_forecast(s_front_m - 0.5 * length, plan)
        times = forecast_times_s()
        best: float | None = None
        for i in np.flatnonzero(candidates).tolist():
            vehicle_id = str(actors.ids[i])
            if vehicle_id in stoppable:
                continue
            lanes = self.world.lanes_ahead_m(vehicle_id)
            if lanes is None:
                continue
            extent = (float(actors.extent_m[i, 0]), float(actors.extent_m[i, 1]))
            meet = first_meeting_s(centres, headings, ego_extent, lanes, float(speed[i]), extent, times)
            if meet is None:
                continue
            travelled = float(np.interp(meet, np.concatenate([[0.0], plan[0]]), np.concatenate([[0.0], plan[1]])))
            stop = max(0.0, travelled - MEETING_BACK_M)
            best = stop if best is None else min(best, stop)
        return best

    def _junction_foes(self, frame: Frame) -> list[JunctionFoe]:
        """SUMO's junction foes for this Frame's step, asked once per step (the gate, the yield
        and the traffic forecast all read them)."""
        if self._foes_step != frame.step:
            self._foes_step, self._foes = frame.step, self.world.junction_foes(YIELD_LOOK_AHEAD_M)
        return self._foes

    def _wait_short_of(self, s_front_m: float, conflict_m: float) -> float:
        """Where the ego waits for a foe whose conflict is `conflict_m` ahead: creeping up to
        short of the conflict (SUMO's drivers wait there), else at the junction's entry."""
        entry = self._junction_entry(s_front_m, conflict_m)
        if entry is None:
            return max(0.0, conflict_m - YIELD_STOP_BACK_M)
        return creep_wait_m(entry, [conflict_m] if self.creep else [])

    def _ego_forecast(self, s_m: float, plan: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The ego's centre and heading along the route at forecast_times_s(), driving its plan."""
        times, distances = plan
        travelled = np.interp(forecast_times_s(), np.concatenate([[0.0], times]), np.concatenate([[0.0], distances]))
        progress = s_m + travelled
        here = self.path.point_along(0.0, progress)
        ahead = self.path.point_along(0.0, progress + 0.5)
        behind = self.path.point_along(0.0, progress - 0.5)
        d = ahead - behind
        return here, np.arctan2(d[:, 1], d[:, 0])

    def _junction_entry(self, s_front_m: float, conflict_m: float) -> float | None:
        """Distance from the front bumper to the entry of the junction that holds a conflict
        `conflict_m` ahead, if the ego has not entered it yet."""
        ahead = [entry for entry, _ in self._junctions_ahead(s_front_m) if entry <= conflict_m]
        return max(ahead) if ahead else None

    def _stop_distance(self, frame: Frame, s_front_m: float) -> float | None:
        """Distance from the front bumper to the stop line the driver would stop at, if any."""
        best: float | None = None
        speed = frame.ego.speed_mps
        lines = self.town.signal_stop_lines
        states = {(t, int(k)): SignalState(int(v)) for t, k, v in zip(frame.signals.tls_ids.tolist(),
                  frame.signals.link_index.tolist(), frame.signals.state.tolist(), strict=True)}  # fmt: skip
        for row, line_m in zip(self._signal_rows.tolist(), self._signal_progress_m.tolist(), strict=True):
            d = line_m - s_front_m
            if not 0.0 <= d <= LOOK_AHEAD_M:
                continue
            state = states.get((str(lines.tls_ids[row]), int(lines.link_index[row])), SignalState.UNKNOWN)
            can_stop = speed * speed / (2.0 * YELLOW_DECEL_MPS2) <= d
            if state in _RED or (state is SignalState.YELLOW and can_stop):
                best = d if best is None else min(best, d)
        for i, line_m in enumerate(self._stop_progress_m.tolist()):
            d = line_m - s_front_m
            if d < -1.0 or d > LOOK_AHEAD_M:
                self._stopped_at.pop(i, None)
                continue
            if abs(speed) < 0.1 and d < 5.0:
                self._stopped_at.setdefault(i, frame.time_s)
            waited = frame.time_s - self._stopped_at.get(i, math.inf)
            if waited < STOP_SIGN_WAIT_S and d >= -STOP_LINE_MARGIN_M:
                best = max(0.0, d) if best is None else min(best, max(0.0, d))
        return None if best is None else max(0.0, best - STOP_LINE_MARGIN_M)

    def _limits_ahead(self, s_m: float, detour: Detour | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(distance ahead m, speed limit m/s) of the route's vertices up to LOOK_AHEAD_M ahead,
        and a detour's, taken at ramp_speed_mps."""
        arc = self.path.vertex_progress_m - s_m
        keep = (arc >= 0.0) & (arc <= LOOK_AHEAD_M)
        curve_here = float(np.interp(s_m, self.path.vertex_progress_m, self._curve_limit_mps))
        here = min(self.path.speed_limit_at(s_m), curve_here)
        distance = np.concatenate([[0.0], arc[keep]])
        limit = np.concatenate([[here], np.minimum(self.path.speed_limit_mps, self._curve_limit_mps)[keep]])
        turns = [(entry - s_m, d) for entry, d in self.path.turns_progress]
        yields = [
            (d, YIELD_APPROACH_MPS)
            for d, direction in turns
            if direction in YIELD_DIRECTIONS and 0 <= d <= LOOK_AHEAD_M
        ]
        if yields:
            distance = np.concatenate([distance, [d for d, _ in yields]])
            limit = np.concatenate([limit, [v for _, v in yields]])
            order = np.argsort(distance, kind="stable")
            distance, limit = distance[order], limit[order]
        if detour is not None:
            span = (max(detour.start_m - s_m, 0.0), max(detour.end_m - s_m, 0.0))
            ramp = detour.ramp_speed_mps
            limit = np.where((distance >= span[0]) & (distance <= span[1]), np.minimum(limit, ramp), limit)
            distance, limit = np.concatenate([distance, span]), np.concatenate([limit, [ramp, ramp]])
            order = np.argsort(distance, kind="stable")
            distance, limit = distance[order], limit[order]
        return distance, limit

    def _allowed_speed(self, limits: tuple[np.ndarray, np.ndarray], travelled_m: float) -> float:
        """The speed from which every lower limit ahead can be reached braking at the driver's
        deceleration, as SUMO's drivers slow before a turn."""
        distance, limit = limits
        ahead = np.maximum(distance - travelled_m, 0.0)
        passed = distance < travelled_m
        allowed = np.sqrt(limit**2 + 2.0 * self.decel * ahead)
        allowed[passed] = np.inf
        current = float(np.interp(travelled_m, distance, limit)) if len(distance) > 1 else float(limit[0])
        return float(min(allowed.min(initial=np.inf), current))

    def _roll(
        self,
        v: float,
        limits: tuple[np.ndarray, np.ndarray],
        stop_d: float | None,
        obstacles: list[tuple[float, float]],
        horizon_s: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, speeds, distances) of the driver model rolled forward from speed v."""
        gaps = [gap for gap, _ in obstacles]
        times, speeds, distances = [], [], []
        travelled = 0.0
        for k in range(1, int(round(horizon_s / self.dt)) + 1):
            v_next = min(self._allowed_speed(limits, travelled), v + self.accel * self.dt)
            for (_, speed), gap in zip(obstacles, gaps, strict=True):
                v_next = min(v_next, self.world.follow_speed_mps(v, gap, speed, LEADER_DECEL_MPS2))
            if stop_d is not None:
                v_next = min(v_next, self.world.stop_speed_mps(v, max(0.0, stop_d - travelled)))
            v_next = max(0.0, v_next)
            travelled += v_next * self.dt
            gaps = [gap + (speed - v_next) * self.dt for (_, speed), gap in zip(obstacles, gaps, strict=True)]
            v = v_next
            times.append(k * self.dt)
            speeds.append(v)
            distances.append(travelled)
        return np.array(times), np.array(speeds), np.array(distances)

    def label(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """(the path's lateral offsets (PATH_POINTS,) m, the speed profile m/s at
        SPEED_PROFILE_TIMES_S) for the state in `frame`."""
        ego = frame.ego
        s = frame.route.distance_along_m
        front = s + 0.5 * ego.length_m
        v0 = max(0.0, ego.speed_mps)
        detour, detour_wait = self._plan_detour(frame, s)
        if self.pass_obstacles:  # the same switch: `blind`-like drivers keep their lane
            self._making_way = make_way(frame, self.town, self.path, self._making_way)
            detour = detour or self._making_way
        limits = self._limits_ahead(s, detour)
        stop_d = self._stop_distance(frame, front)
        free_t, _, free_d = self._roll(v0, limits, stop_d, [], PLAN_HORIZON_S)
        plan = (free_t, free_d)
        stops = [stop_d, self._yield_distance(frame, front, plan), self._gate_distance(frame, front), detour_wait]
        if self.forecast_traffic:
            stops.append(self._traffic_meeting(frame, front, plan))
        stops = [d for d in stops if d is not None]
        leader = self._leader(frame, s, detour)
        obstacles = []
        for gap, speed in ([leader] if leader else []) + self._pedestrians(frame, s, plan):
            held = self._hold_at_entry(front, gap) if speed < SLOW_LEADER_MPS else gap
            if held < gap:
                stops.append(held)
            else:
                obstacles.append((gap, speed))
        stop_d = min(stops) if stops else None
        self.moment = _moment(stop_d, leader, obstacles, detour, v0)
        self.stop_m = stop_point_m(stop_d, obstacles, v0)
        times_a, speeds_a, _ = self._roll(v0, limits, stop_d, obstacles, LABEL_HORIZON_S)
        profile = np.interp(np.array(SPEED_PROFILE_TIMES_S), times_a, speeds_a).astype(np.float32)
        line = None if detour is None else detour.offset_at(s + np.asarray(ROUTE_DISTANCES_M))
        return recovery_offsets(frame.route.lateral_offset_m, v0, line), profile


MOMENTS = ("stop", "leader", "pedestrian", "detour")  # what a label can be made at, beside plain driving
MOMENT_AHEAD_M = 30.0  # a stop or a slower leader this close makes the label a moment's
MOMENT_MOVING_MPS = 0.5  # standing at a stop is not a rare moment (a blocked expert stands for minutes)


def _moment(
    stop_m: float | None, leader: tuple[float, float] | None, obstacles: list[tuple[float, float]],
    detour: Detour | None, speed_mps: float,
) -> str:  # fmt: skip
    """Which rare moment a label is made at: a place to stand within MOMENT_AHEAD_M (stop line,
    red light, yield, a standing leader) approached faster than MOMENT_MOVING_MPS, a pedestrian
    the driver model slows for, a slower leader closing within it, a detour; "" for plain
    driving (standing at a stop included: round 1 of a training spent half its samples so)."""
    if stop_m is not None and stop_m <= MOMENT_AHEAD_M and speed_mps > MOMENT_MOVING_MPS:
        return "stop"
    if len(obstacles) > (1 if leader is not None and leader in obstacles else 0):
        return "pedestrian"
    if leader is not None and leader[0] <= MOMENT_AHEAD_M and leader[1] < speed_mps - 0.5:
        return "leader"
    return "detour" if detour is not None else ""


def stop_point_m(stop_m: float | None, obstacles: list[tuple[float, float]], speed_mps: float) -> float:
    """The stop point of a label, as a log's samples have it (samples.hindsight_stop_m): how far
    ahead the driver model means to stand (a stop line, a yield, a closed gate, a standing
    leader's or pedestrian's gap), within STOP_RANGE_M; NO_STOP_M without one; NaN standing."""
    if speed_mps <= STOP_LABEL_MOVING_MPS:
        return math.nan
    points = [gap for gap, speed in obstacles if speed < STANDING_MPS] + ([stop_m] if stop_m is not None else [])
    nearest = max(0.0, min(points)) if points else math.inf
    return nearest if nearest <= STOP_RANGE_M else NO_STOP_M


def creep_wait_m(entry_m: float, conflicts_m: list[float]) -> float:
    """Where to wait at a closed junction link `entry_m` ahead: short of the nearest conflict
    with a foe that has the right of way (YIELD_STOP_BACK_M before it, at most CREEP_MAX_M past
    the entry), else at the entry's stop line."""
    at_entry = max(0.0, entry_m - STOP_LINE_MARGIN_M)
    if not conflicts_m:
        return at_entry
    creep = min(min(conflicts_m) - YIELD_STOP_BACK_M, entry_m + CREEP_MAX_M)
    return max(at_entry, creep)


def _width_of(frame: Frame, actor_id: str, default_m: float = 2.0) -> float:
    """An actor's width from the Frame (a foe beyond its radius gets a wide car's)."""
    hits = np.flatnonzero(frame.actors.ids == actor_id) if len(frame.actors) else []
    return float(frame.actors.extent_m[hits[0], 1]) if len(hits) else default_m


def _time_to_reach(plan: tuple[np.ndarray, np.ndarray], distance_m: float) -> float:
    """When a (times, distances) plan has driven `distance_m` (inf if not within it)."""
    times, distances = plan
    if distance_m <= 0.0:
        return 0.0
    if not len(distances) or distances[-1] < distance_m:
        return math.inf
    return float(np.interp(distance_m, distances, times))


def _internal_lanes(town: Town, movements: set[tuple[str, str]]) -> frozenset[str]:
    """The junction lanes of a route's movements (SUMO's `via` lanes)."""
    lanes = set()
    for a, b in movements:
        for conn in town.connections_from(a):
            if town.lanes[conn.to_lane].edge_id == b:
                lanes.update(conn.via_lanes)
    return frozenset(lanes)


def curve_speed_limits(path: RoutePath, fillet: bool | None = None) -> np.ndarray:
    """(K,) the speed at each route vertex that keeps the lateral acceleration within
    LATERAL_ACCEL_MPS2 over the curvature there.

    The curvature is the heading change over CURVE_WINDOW_M about the vertex; with `fillet`, the
    higher of that speed and the one for the widest arc that rounds the vertex's corner tangent
    to both its segments, passing within CORNER_CUT_M of the vertex and using at most half of
    each segment: a coarse polyline of a wide bend (a junction lane of a few vertices) keeps
    its own radius, a sharp kink is taken as tightly as the lane lets a car cut it, and a
    cluster of short segments is still one bend over the window."""
    points, arc = path.polyline_m, path.arc_m
    if len(points) < 3:
        return np.full(len(points), np.inf)
    d = np.diff(points, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    windowed = _windowed_curve_limits(arc, heading)
    if CURVE_FILLET if fillet is None else fillet:
        lengths = np.hypot(d[:, 0], d[:, 1])
        turn = np.abs(np.diff(heading))  # at the inner vertices
        half = 0.5 * turn
        with np.errstate(divide="ignore", invalid="ignore"):
            by_cut = CORNER_CUT_M / (1.0 / np.cos(half) - 1.0)
            by_segments = 0.5 * np.minimum(lengths[:-1], lengths[1:]) / np.tan(half)
            radius = np.minimum(by_cut, by_segments)
            inner = np.sqrt(LATERAL_ACCEL_MPS2 * radius)
        inner = np.where(turn > 1e-4, inner, np.inf)
        return np.maximum(windowed, np.concatenate([[np.inf], inner, [np.inf]]))
    return windowed


def _windowed_curve_limits(arc: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """The speed at each vertex for the heading change over CURVE_WINDOW_M about it."""
    # heading as a function of arc length: each segment's heading holds over it, turning at vertices
    at = np.concatenate([arc[:1], np.repeat(arc[1:-1], 2), arc[-1:]])
    value = np.repeat(heading, 2)
    half_window = 0.5 * CURVE_WINDOW_M
    change = np.abs(np.interp(arc + half_window, at, value) - np.interp(arc - half_window, at, value))
    curvature = change / CURVE_WINDOW_M
    with np.errstate(divide="ignore"):
        return np.sqrt(LATERAL_ACCEL_MPS2 / curvature)
