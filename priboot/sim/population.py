"""Where the background population lives on a network too large to populate whole.

A small town is populated whole, at the density's per-km rate over all its road. On a real
city (hundreds of km of road) that would mean thousands of actors for SUMO to step to drive
one route, nearly all of them kilometres from the ego. There, as LB2.0's background activity
does, traffic is kept on a disc around the ego: the density's per-km rate times the road within
the disc; new actors appear in the disc's outer half, out of view, bound for a place within it;
whatever falls farther behind than the disc (and a margin) is removed. Near the ego, `regular`
and `dense` mean what they mean in a small town.
"""

from __future__ import annotations

import numpy as np

from priboot.map.town import Town

REMOVAL_MARGIN_M = 50.0  # beyond radius + this an actor is removed: no flicker at the disc's edge


class PopulationDisc:
    """The disc of `radius_m` around the ego that holds a big network's background traffic."""

    def __init__(self, town: Town, radius_m: float, clearance_m: float) -> None:
        self.radius_m = radius_m
        self.spawn_min_m = max(clearance_m, 0.5 * radius_m)  # spawn in the outer half, never in view
        edges = town.vehicle_edges()
        shapes = [town.lanes[town.edge_lanes[e][0]].shape_m for e in edges]
        self._mid = np.array([s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])
                              for s in shapes]) if edges else np.zeros((0, 2))  # fmt: skip
        self._length_m = np.array([town.lanes[town.edge_lanes[e][0]].length_m for e in edges])

    def road_km(self, xy: np.ndarray) -> float:
        """Km of road (each direction once, as Town.total_road_length_m) with its middle in the disc."""
        inside = np.sum((self._mid - xy) ** 2, axis=1) <= self.radius_m**2
        return float(self._length_m[inside].sum()) / 1000.0

    def within(self, starts: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Which start points lie in the disc: where a trip may go (and, before the ego departs, start)."""
        return np.sum((starts - xy) ** 2, axis=1) <= self.radius_m**2

    def spawn_band(self, starts: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Which start points lie in the disc's outer half: where a new actor appears once the ego drives."""
        d2 = np.sum((starts - xy) ** 2, axis=1)
        return (d2 >= self.spawn_min_m**2) & (d2 <= self.radius_m**2)

    def left_behind(self, positions: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Which actors are beyond the disc and its margin: to be removed."""
        if not len(positions):
            return np.zeros(0, bool)
        return np.sum((positions - xy) ** 2, axis=1) > (self.radius_m + REMOVAL_MARGIN_M) ** 2


def populated_whole(town: Town, whole_network_max_km: float) -> bool:
    """Whether a town is small enough to populate whole (as every synthetic town is)."""
    return town.total_road_length_m / 1000.0 <= whole_network_max_km
