"""Nearest-lane queries: every car lane's centre-line segments, bucketed once in a uniform grid."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: the town module builds lane indexes, so it imports this one
    from priboot.map.town import Lane



@dataclass(frozen=True)
class LaneMatch:
    """The car lane whose centre line is nearest a point."""

    lane_id: str
    distance_m: float  # from the point to the centre line
    heading_rad: float  # the lane's direction of travel there
    width_m: float
    in_junction: bool  # an internal (junction) lane


class LaneIndex:
    """Centre-line segments of lanes in grid cells of `cell_m`; a query scans the 3x3 cells
    around the point, so any lane within `cell_m` of it is found."""

    def __init__(self, lanes: Iterable[Lane], cell_m: float = 20.0) -> None:
        self.cell_m = cell_m
        self.lanes = [ln for ln in lanes if len(ln.shape_m) >= 2]
        starts, ends, owner = [], [], []
        for i, lane in enumerate(self.lanes):
            starts.append(lane.shape_m[:-1])
            ends.append(lane.shape_m[1:])
            owner.append(np.full(len(lane.shape_m) - 1, i))
        self.start_m = np.concatenate(starts) if starts else np.zeros((0, 2))
        self.end_m = np.concatenate(ends) if ends else np.zeros((0, 2))
        self.owner = np.concatenate(owner) if owner else np.zeros(0, int)
        buckets: dict[tuple[int, int], list[int]] = {}
        lo = np.floor(np.minimum(self.start_m, self.end_m) / cell_m).astype(int)
        hi = np.floor(np.maximum(self.start_m, self.end_m) / cell_m).astype(int)
        for s, (x0, y0, x1, y1) in enumerate(np.concatenate([lo, hi], axis=1).tolist()):
            for cx in range(x0, x1 + 1):
                for cy in range(y0, y1 + 1):
                    buckets.setdefault((cx, cy), []).append(s)
        self._cells = {k: np.array(v) for k, v in buckets.items()}
        self._around: dict[tuple[int, int], np.ndarray] = {}
        self._near: dict[tuple[int, int], tuple[np.ndarray, ...] | None] = {}

    def _neighbourhood(self, cx: int, cy: int) -> np.ndarray:
        """Segments of the 3x3 cells around a cell, computed once per cell asked for."""
        key = (cx, cy)
        found = self._around.get(key)
        if found is None:
            parts = [
                self._cells[k] for k in ((cx + i, cy + j) for i in (-1, 0, 1) for j in (-1, 0, 1)) if k in self._cells
            ]
            found = np.unique(np.concatenate(parts)) if parts else np.zeros(0, int)
            self._around[key] = found
        return found

    def _segments_near(self, cx: int, cy: int) -> tuple[np.ndarray, ...] | None:
        """(candidates, their starts, their vectors, their squared lengths, 1 where 0) around a
        cell, kept per cell: a car asks of the same few cells for seconds."""
        key = (cx, cy)
        found = self._near.get(key, False)
        if found is False:
            candidates = self._neighbourhood(cx, cy)
            if len(candidates):
                a = self.start_m[candidates]
                seg = self.end_m[candidates] - a
                seg2 = np.einsum("ij,ij->i", seg, seg)
                found = (candidates, a, seg, np.where(seg2 > 0, seg2, 1.0))
            else:
                found = None
            self._near[key] = found
        return found

    def nearest(self, point_m: np.ndarray) -> LaneMatch | None:
        """The nearest lane, or None when no lane lies within `cell_m` of the point."""
        cx, cy = (math.floor(float(v) / self.cell_m) for v in point_m[:2])
        near = self._segments_near(cx, cy)
        if near is None:
            return None
        candidates, a, seg, seg2_safe = near
        p = np.asarray(point_m[:2], float)
        t = np.clip(np.einsum("ij,ij->i", p - a, seg) / seg2_safe, 0.0, 1.0)
        gap = a + t[:, None] * seg - p
        dist2 = np.einsum("ij,ij->i", gap, gap)
        best = int(np.argmin(dist2))
        lane = self.lanes[int(self.owner[candidates[best]])]
        return LaneMatch(
            lane_id=lane.id,
            distance_m=math.sqrt(float(dist2[best])),
            heading_rad=math.atan2(float(seg[best, 1]), float(seg[best, 0])),
            width_m=lane.width_m,
            in_junction=lane.function == "internal",
        )
