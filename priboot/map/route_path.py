"""A route's centre line: the lanes a car follows through its edges, as one polyline."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from logs.errors import PribootError
from priboot.map.town import Connection, Town


@dataclass(frozen=True)
class RoutePath:
    """polyline_m: (K, 2); arc_m: (K,) cumulative length; lane_ids: the lanes followed;
    speed_limit_mps: (K,) the limit of the lane (or junction lane) each vertex lies on."""

    polyline_m: np.ndarray
    arc_m: np.ndarray
    lane_ids: tuple[str, ...]
    start_m: float  # arc length of the route's start (its start offset on the first edge)
    speed_limit_mps: np.ndarray
    # (arc length where the route enters a junction, SUMO direction of the movement: s, l, r, t,
    # L, R) for every junction it crosses, in order
    turns: tuple[tuple[float, str], ...] = ()
    # (arc length of the entry, of the exit) of every junction it crosses, in order
    junctions: tuple[tuple[float, float], ...] = ()

    @property
    def length_m(self) -> float:
        """Length still to drive from the start offset to the end of the last edge."""
        return float(self.arc_m[-1] - self.start_m)

    # Two distances: `progress_m` is from the route's start (what a Frame's RouteProgress and
    # every driver use); `arc_m` is along the whole polyline (the start offset included), what
    # `arc_m`, `turns` and `junctions` hold. progress_m + start_m = arc_m. Callers work in
    # progress: the views below give the polyline's vertices, turns and junctions in it.

    @cached_property
    def vertex_progress_m(self) -> np.ndarray:
        """(K,) progress of each polyline vertex (negative before the start offset)."""
        return self.arc_m - self.start_m

    @cached_property
    def turns_progress(self) -> tuple[tuple[float, str], ...]:
        """(progress where the route enters a junction, SUMO direction), in order."""
        return tuple((entry - self.start_m, d) for entry, d in self.turns)

    @cached_property
    def junctions_progress(self) -> tuple[tuple[float, float], ...]:
        """(progress of the entry, of the exit) of every junction crossed, in order."""
        return tuple((a - self.start_m, b - self.start_m) for a, b in self.junctions)

    def vertex_index(self, progress_m: float) -> int:
        """The index of the first vertex at or beyond `progress_m` (len(polyline) past the end)."""
        return int(np.searchsorted(self.vertex_progress_m, progress_m))

    def progress_of_arc(self, arc_length_m: float | np.ndarray) -> float | np.ndarray:
        """Progress of arc lengths along the whole polyline (what projecting onto it gives)."""
        return arc_length_m - self.start_m

    def speed_limit_at(self, progress_m: float) -> float:
        """The speed limit `progress_m` from the route start (the lower of the two ends of the
        segment there, so a car slows before a junction lane rather than inside it)."""
        s = progress_m + self.start_m
        i = min(max(0, bisect.bisect_right(self._arc_list, s) - 1), len(self.arc_m) - 2)
        return float(min(self.speed_limit_mps[i], self.speed_limit_mps[i + 1]))

    def point_along(self, progress_m: float, ahead_m: float | np.ndarray = 0.0) -> np.ndarray:
        """The route's point(s) `ahead_m` beyond `progress_m` from its start (clipped to its ends)."""
        return self.point_at(self.start_m + progress_m + ahead_m)

    def point_at(self, arc_length_m: float | np.ndarray) -> np.ndarray:
        """The point(s) at arc lengths along the whole polyline (see point_along for progress)."""
        s = np.clip(arc_length_m, 0.0, self.arc_m[-1])
        x = np.interp(s, self.arc_m, self.polyline_m[:, 0])
        y = np.interp(s, self.arc_m, self.polyline_m[:, 1])
        return np.stack([x, y], axis=-1)

    def project(
        self, point_m: np.ndarray, hint_m: float | None = None, window_m: tuple[float, float] = (30.0, 60.0)
    ) -> tuple[float, float]:
        """(arc length from the route start, signed lateral offset, + = left) of a point.

        With a hint (the last known progress), only the part of the line from hint - 30 m
        to hint + 60 m is searched, so a route that passes near itself is not confused.
        A plain-Python scan: per step the window holds a handful of segments, where numpy's
        per-call overhead would cost more than the arithmetic.
        """
        arcs, pts = self._arc_list, self._points_list
        lo, hi = 0, len(pts) - 1
        if hint_m is not None:
            s = hint_m + self.start_m
            lo = max(0, bisect.bisect_left(arcs, s - window_m[0]) - 1)
            hi = min(len(arcs) - 1, bisect.bisect_left(arcs, s + window_m[1]) + 1)
            hi = max(hi, lo + 1)
        px, py = float(point_m[0]), float(point_m[1])
        best = (math.inf, 0.0, 0.0)
        for i in range(lo, hi):
            ax, ay = pts[i]
            bx, by = pts[i + 1]
            dx, dy = bx - ax, by - ay
            seg2 = dx * dx + dy * dy
            t = 0.0 if seg2 <= 0 else min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / seg2))
            cx, cy = ax + t * dx - px, ay + t * dy - py
            dist2 = cx * cx + cy * cy
            if dist2 < best[0]:
                cross = dx * (py - ay) - dy * (px - ax)
                best = (dist2, arcs[i] + t * math.sqrt(seg2), math.copysign(math.sqrt(dist2), cross))
        return best[1] - self.start_m, best[2]

    @cached_property
    def _points_list(self) -> list[tuple[float, float]]:
        return [(float(x), float(y)) for x, y in self.polyline_m]

    @cached_property
    def _arc_list(self) -> list[float]:
        return self.arc_m.tolist()


def route_movements(town: Town, path: RoutePath) -> tuple[list[str], set[tuple[str, str]]]:
    """The edges a route path follows, and its movements (edge, next edge) through junctions."""
    edges = [town.lanes[ln].edge_id for ln in path.lane_ids]
    return edges, set(zip(edges, edges[1:], strict=False))


def _lanes_reaching(town: Town, from_edge: str, to_lanes: set[str]) -> dict[str, str]:
    """Lanes of from_edge with a connection into one of to_lanes -> that connection's to_lane."""
    result: dict[str, str] = {}
    for conn in town.connections_from(from_edge):
        if conn.to_lane in to_lanes and "passenger" in town.lanes[conn.from_lane].allowed:
            result.setdefault(conn.from_lane, conn.to_lane)
    return result


def _movements(town: Town, edge: str, from_lane: str, to_lanes: set[str]) -> list[Connection]:
    return [c for c in town.connections_from(edge) if c.from_lane == from_lane and c.to_lane in to_lanes]


def build_route_path(town: Town, edges: list[str] | tuple[str, ...], start_offset_m: float = 0.0) -> RoutePath:
    """The lanes to follow: backwards, the lanes that can still reach the rest of the route;
    forwards, the rightmost such lane, so the line changes lane only where it must."""
    vehicle_lanes = [[ln for ln in town.edge_lanes[e] if "passenger" in town.lanes[ln].allowed] for e in edges]
    for e, lanes in zip(edges, vehicle_lanes, strict=True):
        if not lanes:
            raise PribootError(f"edge {e!r} has no lane a car may use")
    reachable: list[set[str]] = [set() for _ in edges]
    reachable[-1] = set(vehicle_lanes[-1])
    for i in range(len(edges) - 2, -1, -1):
        reachable[i] = set(_lanes_reaching(town, edges[i], reachable[i + 1]))
        if not reachable[i]:
            reachable[i] = set(_lanes_reaching(town, edges[i], set(vehicle_lanes[i + 1])))
        if not reachable[i]:
            raise PribootError(f"edge {edges[i]!r} does not connect to {edges[i + 1]!r}")

    def rightmost(candidates: set[str], edge_index: int) -> str:
        return next(ln for ln in vehicle_lanes[edge_index] if ln in candidates)

    points: list[np.ndarray] = []
    speeds: list[np.ndarray] = []
    lane_ids: list[str] = []
    turn_points: list[tuple[int, str]] = []  # (index of the junction-entry point, direction)
    exit_points: list[int] = []  # index of each junction's last point

    def add(lane_id: str, shape: np.ndarray) -> None:
        points.append(shape)
        speeds.append(np.full(len(shape), town.lanes[lane_id].speed_limit_mps))

    lane = rightmost(reachable[0], 0)
    start_m = 0.0
    for i in range(len(edges)):
        if lane not in reachable[i]:  # a lane change this edge cannot avoid
            lane = rightmost(reachable[i], i)
        shape = town.lanes[lane].shape_m
        if i == 0:
            start_m = min(max(0.0, start_offset_m), town.lanes[lane].length_m - 0.1)
        add(lane, shape)
        lane_ids.append(lane)
        if i + 1 < len(edges):
            conns = _movements(town, edges[i], lane, reachable[i + 1]) or _movements(
                town, edges[i], lane, set(vehicle_lanes[i + 1])
            )
            if not conns:  # change to a lane that has the movement, still on this edge
                lane = rightmost(set(_lanes_reaching(town, edges[i], reachable[i + 1])), i)
                add(lane, town.lanes[lane].shape_m[-1:])
                conns = _movements(town, edges[i], lane, reachable[i + 1])
            conn = conns[0]
            turn_points.append((sum(len(p) for p in points) - 1, conn.direction))
            for via in conn.via_lanes:
                if via in town.lanes:
                    add(via, town.lanes[via].shape_m)
            exit_points.append(sum(len(p) for p in points) - 1)
            lane = conn.to_lane
    polyline = np.concatenate(points)
    raw_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    turns = tuple((float(raw_arc[i]), direction) for i, direction in turn_points)
    spans = zip(turn_points, exit_points, strict=True)
    junctions = tuple((float(raw_arc[i]), float(raw_arc[j])) for (i, _), j in spans)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(polyline, axis=0), axis=1) > 1e-6])
    polyline = polyline[keep]
    speed = np.concatenate(speeds)[keep]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    return RoutePath(polyline, arc, tuple(lane_ids), start_m, speed, turns, junctions)
