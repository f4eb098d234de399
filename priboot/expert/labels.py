"""Privileged labels for bootstrapping: what the human-style driver (SUMO's Krauss model, the
driver of the logs) would do in a state the expert reached.

Computed from privileged state, never from the scorer:
- the desired speed: the route's speed limit there;
- obstacles: the nearest vehicle, bicycle or pedestrian whose footprint reaches into the
  route's corridor ahead (vehicles within CORRIDOR_M + half their width of the route centre
  line, pedestrians within PEDESTRIAN_CORRIDOR_M), followed with SUMO's follow speed for the gap
  (bumper to bumper minus MIN_GAP_M) and its speed along the route;
- signals: the stop line of the route's movement ahead, when its light is red or red-yellow,
  or yellow with room to stop; SUMO's stop speed for the distance to it;
- stop signs: the stop line of a stop-controlled approach ahead, until the ego has stood at it
  for STOP_SIGN_WAIT_S.
The speed is rolled forward LABEL_HORIZON_S at the world's step with those functions (the
obstacle moving at its speed), which gives the target speed (the speed 1 s ahead) and the
distance driven at each waypoint time. Waypoints lie on the route centre line at those
distances, shifted by the ego's lateral offset faded out as in the perturbed samples, so the
label steers back to the route.
"""

from __future__ import annotations

import math

import numpy as np

from logs.frame import ActorClass, Frame, SignalState
from priboot.expert.features import to_ego_frame
from priboot.expert.samples import TARGET_SPEED_AHEAD_S, WAYPOINT_TIMES_S, smoothstep
from priboot.geometry import project_onto_polyline
from priboot.route_path import RoutePath, route_movements
from priboot.town import StopLines, Town
from priboot.world import World

CORRIDOR_M = 1.4
PEDESTRIAN_CORRIDOR_M = 2.2
LOOK_AHEAD_M = 60.0
MIN_GAP_M = 2.5  # SUMO's default minGap, the ego's vType's
LEADER_DECEL_MPS2 = 4.5
YELLOW_DECEL_MPS2 = 4.5  # stop on yellow when this deceleration suffices
STOP_SIGN_WAIT_S = 0.2  # SUMO's drivers halt for about a step
STOP_LINE_MARGIN_M = 0.3
RECOVERY_S = 2.0
# SUMO's drivers approach a movement that must yield (left turns here: permissive green or a
# minor link) slowly enough to stop for foes; the label enters such junctions at this speed.
YIELD_DIRECTIONS = frozenset({"l", "L"})
YIELD_APPROACH_MPS = 5.0
LABEL_HORIZON_S = 2.0
_RED = {SignalState.RED, SignalState.RED_YELLOW}


class DriverModelLabeller:
    def __init__(self, world: World, town: Town, path: RoutePath) -> None:
        self.world, self.town, self.path = world, town, path
        self.dt = world.config.step_length_s
        self.accel = world.profile.accel_mps2
        self.decel = world.profile.decel_mps2
        edges, movements = route_movements(town, path)
        self._signal_rows, self._signal_arc = self._route_lines(town.signal_stop_lines, movements)
        stop_lines = town.stop_sign_lines
        on_route = [i for i, ln in enumerate(stop_lines.lane_ids.tolist()) if town.lanes[ln].edge_id in edges]
        self._stop_arc = self._arcs(stop_lines.segment_m[on_route]) if on_route else np.zeros(0)
        self._stopped_at: dict[int, float] = {}  # stop-sign index -> time the ego stood there since

    def _route_lines(self, lines: StopLines, movements: set[tuple[str, str]]) -> tuple[np.ndarray, np.ndarray]:
        rows = [
            i for i, (a, b) in enumerate(zip(lines.lane_ids.tolist(), lines.to_lane_ids.tolist(), strict=True))
            if (self.town.lanes[a].edge_id, self.town.lanes[b].edge_id) in movements
        ]  # fmt: skip
        return np.array(rows, int), (self._arcs(lines.segment_m[rows]) if rows else np.zeros(0))

    def _arcs(self, segments: np.ndarray) -> np.ndarray:
        """Arc length (from the route start offset) of each stop line's middle."""
        mids = segments.reshape(-1, 2, 2).mean(axis=1)
        arc, _, _ = project_onto_polyline(mids, self.path.polyline_m)
        return arc - self.path.start_m

    def _leader(self, frame: Frame, s_m: float) -> tuple[float, float] | None:
        """(gap m, speed along the route m/s) of the nearest obstacle in the corridor ahead."""
        actors = frame.actors
        if not len(actors):
            return None
        lo = int(np.searchsorted(self.path.arc_m, self.path.start_m + s_m - 5.0))
        hi = int(np.searchsorted(self.path.arc_m, self.path.start_m + s_m + LOOK_AHEAD_M)) + 1
        lo, hi = max(0, lo - 1), min(len(self.path.arc_m), max(hi, lo + 2))
        window = self.path.polyline_m[lo:hi]
        arc, lateral, seg = project_onto_polyline(actors.pose[:, :2], window)
        arc = arc + self.path.arc_m[lo] - self.path.start_m
        ahead = arc - s_m
        pedestrian = actors.actor_class == ActorClass.PEDESTRIAN
        corridor = np.where(pedestrian, PEDESTRIAN_CORRIDOR_M, CORRIDOR_M + 0.5 * actors.extent_m[:, 1])
        # the route's lane and the lane the ego is in now (it may have changed lane, or be recovering)
        offset = frame.route.lateral_offset_m
        in_corridor = (np.abs(lateral) <= corridor) | (np.abs(lateral - offset) <= corridor)
        half_lengths = 0.5 * (frame.ego.length_m + actors.extent_m[:, 0])
        candidates = np.flatnonzero(in_corridor & (ahead > 0.0) & (ahead < LOOK_AHEAD_M))
        if not len(candidates):
            return None
        i = int(candidates[np.argmin(ahead[candidates])])
        direction = window[min(seg[i] + 1, len(window) - 1)] - window[seg[i]]
        norm = float(np.hypot(*direction)) or 1.0
        speed_along = max(0.0, float(actors.velocity_mps[i] @ direction) / norm)
        return float(ahead[i] - half_lengths[i] - MIN_GAP_M), speed_along

    def _stop_distance(self, frame: Frame, s_front_m: float) -> float | None:
        """Distance from the front bumper to the stop line the driver would stop at, if any."""
        best: float | None = None
        speed = frame.ego.speed_mps
        lines = self.town.signal_stop_lines
        states = {(t, int(k)): SignalState(int(v)) for t, k, v in zip(frame.signals.tls_ids.tolist(),
                  frame.signals.link_index.tolist(), frame.signals.state.tolist(), strict=True)}  # fmt: skip
        for row, arc in zip(self._signal_rows.tolist(), self._signal_arc.tolist(), strict=True):
            d = arc - s_front_m
            if not 0.0 <= d <= LOOK_AHEAD_M:
                continue
            state = states.get((str(lines.tls_ids[row]), int(lines.link_index[row])), SignalState.UNKNOWN)
            can_stop = speed * speed / (2.0 * YELLOW_DECEL_MPS2) <= d
            if state in _RED or (state is SignalState.YELLOW and can_stop):
                best = d if best is None else min(best, d)
        for i, arc in enumerate(self._stop_arc.tolist()):
            d = arc - s_front_m
            if d < -1.0 or d > LOOK_AHEAD_M:
                self._stopped_at.pop(i, None)
                continue
            if abs(speed) < 0.1 and d < 5.0:
                self._stopped_at.setdefault(i, frame.time_s)
            waited = frame.time_s - self._stopped_at.get(i, math.inf)
            if waited < STOP_SIGN_WAIT_S and d >= -STOP_LINE_MARGIN_M:
                best = max(0.0, d) if best is None else min(best, max(0.0, d))
        return None if best is None else max(0.0, best - STOP_LINE_MARGIN_M)

    def _limits_ahead(self, s_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(distance ahead m, speed limit m/s) of the route's vertices up to LOOK_AHEAD_M ahead."""
        arc = self.path.arc_m - self.path.start_m - s_m
        keep = (arc >= 0.0) & (arc <= LOOK_AHEAD_M)
        here = self.path.speed_limit_at(s_m)
        distance = np.concatenate([[0.0], arc[keep]])
        limit = np.concatenate([[here], self.path.speed_limit_mps[keep]])
        turns = [(entry - self.path.start_m - s_m, d) for entry, d in self.path.turns]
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

    def label(self, frame: Frame) -> tuple[np.ndarray, float]:
        """(waypoints (K, 2) in the ego frame, target speed m/s) for the state in `frame`."""
        ego = frame.ego
        s = frame.route.distance_along_m
        front = s + 0.5 * ego.length_m
        leader = self._leader(frame, s)
        stop_d = self._stop_distance(frame, front)
        v, travelled = max(0.0, ego.speed_mps), 0.0
        gap = leader[0] if leader else None
        steps = int(round(LABEL_HORIZON_S / self.dt))
        times, speeds, distances = [], [], []
        limits = self._limits_ahead(s)
        for k in range(1, steps + 1):
            limit = self._allowed_speed(limits, travelled)
            v_next = min(limit, v + self.accel * self.dt)
            if gap is not None:
                v_next = min(v_next, self.world.follow_speed_mps(v, gap, leader[1], LEADER_DECEL_MPS2))  # type: ignore[index]
            if stop_d is not None:
                v_next = min(v_next, self.world.stop_speed_mps(v, max(0.0, stop_d - travelled)))
            v_next = max(0.0, v_next)
            travelled += v_next * self.dt
            if gap is not None:
                gap += (leader[1] - v_next) * self.dt  # type: ignore[index]
            v = v_next
            times.append(k * self.dt)
            speeds.append(v)
            distances.append(travelled)
        times_a, dist_a = np.array(times), np.array(distances)
        target_speed = float(np.interp(TARGET_SPEED_AHEAD_S, times_a, np.array(speeds)))
        at = np.interp(np.array(WAYPOINT_TIMES_S), times_a, dist_a)
        arcs = self.path.start_m + s + at
        centre = self.path.point_at(arcs)
        ahead = self.path.point_at(arcs + 0.5)
        d = ahead - centre
        normals = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
        fade = 1.0 - smoothstep(np.array(WAYPOINT_TIMES_S) / RECOVERY_S)
        points = centre + normals * (frame.route.lateral_offset_m * fade)[:, None]
        return to_ego_frame(points, ego.x_m, ego.y_m, ego.yaw_rad).astype(np.float32), target_speed
