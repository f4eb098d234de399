"""Events that end a route: deviation, blocked, timeout (Leaderboard 2.0 thresholds).

- Route deviation: the ego's centre is more than DEVIATION_M (30 m) from the route centre line.
- Blocked: the ego has been below BLOCKED_SPEED_MPS (0.1 m/s) for BLOCKED_TIME_S (180 s).
- Route timeout: the drive has lasted the route's budget (metrics.context.route_budget_s:
  0.5 s per metre of route + 60 s).
"""

from __future__ import annotations

from logs.frame import Frame
from metrics.context import RouteContext
from metrics.events import Infraction, InfractionKind

DEVIATION_M = 30.0
BLOCKED_SPEED_MPS = 0.1
BLOCKED_TIME_S = 180.0


class RouteDeviation:
    def __init__(self, context: RouteContext) -> None:
        self._fired = False

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        off_m = abs(frame.route.lateral_offset_m)
        if self._fired or off_m <= DEVIATION_M:
            return []
        self._fired = True
        return [
            Infraction(
                kind=InfractionKind.ROUTE_DEVIATION,
                time_s=frame.time_s,
                x_m=frame.ego.x_m,
                y_m=frame.ego.y_m,
                description=f"{off_m:.1f} m from the route, {frame.route.distance_along_m:.0f} m along it",
            )
        ]

    def finish(self, last: Frame | None) -> list[Infraction]:
        return []


class Blocked:
    def __init__(self, context: RouteContext) -> None:
        self._slow_since_s: float | None = None
        self._fired = False

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        if abs(frame.ego.speed_mps) >= BLOCKED_SPEED_MPS:
            self._slow_since_s = None
            return []
        if self._slow_since_s is None:
            self._slow_since_s = frame.time_s
        if self._fired or frame.time_s - self._slow_since_s < BLOCKED_TIME_S:
            return []
        self._fired = True
        return [
            Infraction(
                kind=InfractionKind.VEHICLE_BLOCKED,
                time_s=frame.time_s,
                x_m=frame.ego.x_m,
                y_m=frame.ego.y_m,
                description=f"below {BLOCKED_SPEED_MPS} m/s since t={self._slow_since_s:.1f} s, "
                f"{frame.route.distance_along_m:.0f} m along the route",
            )
        ]

    def finish(self, last: Frame | None) -> list[Infraction]:
        return []


class RouteTimeout:
    def __init__(self, context: RouteContext) -> None:
        self._budget_s = context.budget_s
        self._start_s: float | None = None
        self._fired = False

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        if self._start_s is None:
            self._start_s = frame.time_s
        if self._fired or frame.time_s - self._start_s < self._budget_s:
            return []
        self._fired = True
        return [
            Infraction(
                kind=InfractionKind.ROUTE_TIMEOUT,
                time_s=frame.time_s,
                x_m=frame.ego.x_m,
                y_m=frame.ego.y_m,
                description=f"the {self._budget_s:.0f} s budget ran out "
                f"{frame.route.distance_along_m:.0f} m along the route",
            )
        ]

    def finish(self, last: Frame | None) -> list[Infraction]:
        return []
