"""Stop lines as the ego meets them: crossing tests, stop zones, and which stop signs it has obeyed.

One rule for the scorer (metrics' stop-sign infraction) and the BEV's stop mask: the ego has
stopped at a stop line when it was below STOP_SPEED_MPS (0.1 m/s, as the leaderboard) with its
front bumper in the stop zone, the last STOP_ZONE_M metres of the lane before the line, within
half the lane width + ZONE_LATERAL_MARGIN_M of its centre.
"""

from __future__ import annotations

import math

import numpy as np

from logs.frame import EgoState
from priboot.map.town import StopLines, Town

STOP_SPEED_MPS = 0.1
STOP_ZONE_M = 5.0
ZONE_LATERAL_MARGIN_M = 0.5
_NEAR_M = 20.0  # only stop lines this close to the bumper are tested
_POOL_REUSE_M = 10.0
_POOL_MARGIN_M = _POOL_REUSE_M + 1.0


def front_bumper_m(ego: EgoState) -> np.ndarray:
    """Centre of the ego's front bumper (2,)."""
    half = 0.5 * ego.length_m
    return np.array([ego.x_m + half * math.cos(ego.yaw_rad), ego.y_m + half * math.sin(ego.yaw_rad)])


class StopLineGeometry:
    """Stop-line segments with the direction of travel across each, for crossing tests."""

    def __init__(self, town: Town, lines: StopLines) -> None:
        self.lines = lines
        seg = lines.segment_m.reshape(-1, 2, 2)
        self.a, self.b = seg[:, 0], seg[:, 1]
        self.mid = 0.5 * (self.a + self.b)
        direction = []
        for lane_id in lines.lane_ids.tolist():
            shape = town.lanes[lane_id].shape_m
            d = shape[-1] - shape[-2]
            direction.append(d / max(1e-9, float(np.linalg.norm(d))))
        self.direction = np.array(direction).reshape(-1, 2)
        self.half_width_m = np.array([0.5 * town.lanes[ln].width_m for ln in lines.lane_ids.tolist()])
        self._pool_centre_m: tuple[float, float] | None = None  # _near's pool of candidates
        self._pool, self._pool_mid = np.zeros(0, int), np.zeros((0, 2))

    def _near(self, point_m: np.ndarray) -> np.ndarray:
        """The lines within _NEAR_M of the point, in index order. Tested among a pool of the
        lines within _NEAR_M + _POOL_MARGIN_M of where the pool was drawn, kept while the point
        stays within _POOL_REUSE_M of there (the same answer: each line's test is the same
        arithmetic, and the triangle inequality keeps every answer in the pool, with a metre
        to spare for rounding), so a frame tests tens of lines rather than a city's thousands."""
        centre = self._pool_centre_m
        if centre is None or (point_m[0] - centre[0]) ** 2 + (point_m[1] - centre[1]) ** 2 > _POOL_REUSE_M**2:
            gap = self.mid - point_m
            self._pool = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= (_NEAR_M + _POOL_MARGIN_M) ** 2)
            self._pool_mid = self.mid[self._pool]
            self._pool_centre_m = centre = (float(point_m[0]), float(point_m[1]))
        gap = self._pool_mid - point_m
        return self._pool[np.einsum("ij,ij->i", gap, gap) <= _NEAR_M**2]

    def crossed(self, start_m: np.ndarray, end_m: np.ndarray) -> np.ndarray:
        """Indices of the lines that the motion start -> end crosses forwards."""
        if start_m[0] == end_m[0] and start_m[1] == end_m[1]:
            return np.zeros(0, int)
        near = self._near(end_m)
        if not len(near):
            return near
        a, b, d = self.a[near], self.b[near], self.direction[near]
        motion = end_m - start_m

        def side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
            return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

        s1, s2 = side(a, b, start_m), side(a, b, end_m)
        s3, s4 = side(start_m, end_m, a), side(start_m, end_m, b)
        # end on the line counts (s2 == 0); start on it does not, so a crossing counts once
        hits = (s1 * s2 <= 0) & (s1 != 0) & (s3 * s4 <= 0) & (d @ motion > 0)
        return near[hits]

    def in_zone(self, point_m: np.ndarray, zone_m: float) -> np.ndarray:
        """Indices of the lines whose stop zone (zone_m before the line) holds the point."""
        near = self._near(point_m)
        rel = point_m - self.mid[near]
        d = self.direction[near]
        along = np.einsum("ij,ij->i", rel, d)
        lateral = np.abs(rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0])
        inside = (along >= -zone_m) & (along <= 0.0) & (lateral <= self.half_width_m[near] + ZONE_LATERAL_MARGIN_M)
        return near[inside]


class StopSignMemory:
    """Which stop-sign lines the ego of one drive has stopped at and not yet crossed. Feed it the
    drive's ego states in order; `update` returns the lines crossed without stopping."""

    def __init__(self, town: Town) -> None:
        self.geometry = StopLineGeometry(town, town.stop_sign_lines)
        self.stopped: set[int] = set()
        self.last_crossed: int | None = None  # the line just behind the ego, obeyed or not
        self._front_m: np.ndarray | None = None

    def reset(self) -> None:
        self.stopped.clear()
        self.last_crossed = None
        self._front_m = None

    def obeyed_or_behind(self) -> list[int]:
        """The lines the stop mask hides: stopped at, or the one just crossed."""
        return [*self.stopped, *([] if self.last_crossed is None else [self.last_crossed])]

    def update(self, ego: EgoState) -> list[int]:
        if not len(self.geometry.lines):
            return []
        front = front_bumper_m(ego)
        if abs(ego.speed_mps) < STOP_SPEED_MPS:
            self.stopped.update(self.geometry.in_zone(front, STOP_ZONE_M).tolist())
        previous, self._front_m = self._front_m, front
        if previous is None:
            return []
        ran = []
        for i in self.geometry.crossed(previous, front).tolist():
            self.last_crossed = i
            if i in self.stopped:
                self.stopped.discard(i)
            else:
                ran.append(i)
        return ran
