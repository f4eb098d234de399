"""Driving outside the route's lanes, as a share of the completed route (Leaderboard 2.0 rule).

A Frame is outside when the ego's centre is farther than half a lane width + ALLOWED_OUT_M
(0.5 m) from the centre line of the nearest car lane, or when, on a street (not inside a
junction, where lanes cross every way), that nearest lane runs more than WRONG_WAY_DEG (120
deg) against the ego's heading. The route distance gained during outside Frames, over all the
route distance gained, is the percentage; one event at the end carries it. Between the trigger and
the clearing point of an obstacle scenario (metrics.context.OPPOSITE_LANE_KINDS) the heading test is
off, as in the leaderboard: passing through the opposite lane there is not outside.
"""

from __future__ import annotations

import math

from logs.frame import Frame
from metrics.context import Detector, RouteContext
from metrics.events import Infraction, InfractionKind

ALLOWED_OUT_M = 0.5
WRONG_WAY_DEG = 120.0


class OutsideRouteLanes(Detector):
    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._lanes = context.town.car_lane_index
        self._best_progress_m: float | None = None
        self.completed_m = 0.0
        self.outside_m = 0.0
        self._first_outside: tuple[float, float, float] | None = None

    def is_outside(self, frame: Frame) -> bool:
        ego = frame.ego
        match = self._lanes.nearest((ego.x_m, ego.y_m))
        if match is None or match.distance_m > 0.5 * match.width_m + ALLOWED_OUT_M:
            return True
        if match.in_junction or self._opposite_lane_allowed(frame.route.distance_along_m):
            return False
        angle = abs(math.degrees(math.remainder(ego.yaw_rad - match.heading_rad, 2 * math.pi)))
        return angle > WRONG_WAY_DEG

    def _opposite_lane_allowed(self, progress_m: float) -> bool:
        return any(s.allows_opposite_lane and s.trigger_m <= progress_m <= s.clear_m for s in self.context.scenarios)

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        progress = frame.route.distance_along_m
        if self._best_progress_m is None:
            self._best_progress_m = progress
            return []
        gained = max(0.0, progress - self._best_progress_m)
        self._best_progress_m = max(self._best_progress_m, progress)
        if gained > 0.0:
            self.completed_m += gained
            if self.is_outside(frame):
                self.outside_m += gained
                if self._first_outside is None:
                    self._first_outside = (frame.time_s, frame.ego.x_m, frame.ego.y_m)
        return []

    def finish(self, last: Frame | None) -> list[Infraction]:
        if self.outside_m <= 0.0 or self._first_outside is None:
            return []
        pct = 100.0 * self.outside_m / self.completed_m
        t, x, y = self._first_outside
        return [
            Infraction(
                kind=InfractionKind.OUTSIDE_ROUTE_LANES,
                time_s=t,
                x_m=x,
                y_m=y,
                description=f"drove {self.outside_m:.1f} m outside its lanes ({pct:.2f}% of the completed route), "
                f"first at t={t:.1f} s",
                percentage=pct,
                distance_m=self.outside_m,
            )
        ]
