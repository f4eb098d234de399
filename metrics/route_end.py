"""Events that end a route: deviation, blocked, timeout (Leaderboard 2.0 thresholds).

- Route deviation: the ego's centre is more than DEVIATION_M (30 m) from the route centre line.
- Blocked: the ego has been below BLOCKED_SPEED_MPS (0.1 m/s) for BLOCKED_TIME_S (180 s).
- Route timeout: the drive has lasted the route's budget (metrics.context.route_budget_s:
  0.5 s per metre of route + 60 s).

Each fires at most once: the route ends there.
"""

from __future__ import annotations

from logs.frame import Frame
from metrics.context import Detector, RouteContext
from metrics.events import Infraction, InfractionKind

DEVIATION_M = 30.0
BLOCKED_SPEED_MPS = 0.1
BLOCKED_TIME_S = 180.0


class _RouteEnd(Detector):
    kind: InfractionKind

    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._fired = False

    def reason(self, frame: Frame) -> str | None:
        """Why the route ends at this Frame, or None while it goes on."""
        raise NotImplementedError

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        reason = None if self._fired else self.reason(frame)
        if reason is None:
            return []
        self._fired = True
        where = f"{frame.route.distance_along_m:.0f} m along the route"
        return [Infraction.at_ego(frame, self.kind, f"{reason}, {where}")]


class RouteDeviation(_RouteEnd):
    kind = InfractionKind.ROUTE_DEVIATION

    def reason(self, frame: Frame) -> str | None:
        off_m = abs(frame.route.lateral_offset_m)
        return f"{off_m:.1f} m from the route" if off_m > DEVIATION_M else None


class Blocked(_RouteEnd):
    kind = InfractionKind.VEHICLE_BLOCKED

    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._slow_since_s: float | None = None

    def reason(self, frame: Frame) -> str | None:
        if abs(frame.ego.speed_mps) >= BLOCKED_SPEED_MPS:
            self._slow_since_s = None
            return None
        if self._slow_since_s is None:
            self._slow_since_s = frame.time_s
        if frame.time_s - self._slow_since_s < BLOCKED_TIME_S:
            return None
        return f"below {BLOCKED_SPEED_MPS} m/s since t={self._slow_since_s:.1f} s"


class RouteTimeout(_RouteEnd):
    kind = InfractionKind.ROUTE_TIMEOUT

    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._start_s: float | None = None

    def reason(self, frame: Frame) -> str | None:
        if self._start_s is None:
            self._start_s = frame.time_s
        budget_s = self.context.budget_s
        return f"the {budget_s:.0f} s budget ran out" if frame.time_s - self._start_s >= budget_s else None
