"""The route monitor: every detector over one drive's Frames, live or replayed, the same code.

Feed Frames in order with `update`; stop when `ended` (route completed, deviated, blocked or
timed out); `finish` gives the RouteOutcome, which metrics.scores turns into scores under a
rule set. A route counts as completed, as the leaderboard's, once the ego's progress reaches
99 % of the route and lies within 10 m of its end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from logs.frame import Frame
from metrics.collisions import ActorCollisions, LayoutCollisions
from metrics.context import Detector, RouteContext, ScenarioSpan
from metrics.events import FAILURE_REASONS, ROUTE_ENDING, Infraction, InfractionKind
from metrics.lanes import OutsideRouteLanes
from metrics.route_end import Blocked, RouteDeviation, RouteTimeout
from metrics.scenario_timeouts import ScenarioResult, ScenarioTimeouts
from metrics.traffic_control import RedLights, StopSigns
from metrics.traffic_speed import EmergencyVehicleYield, MinimumSpeed
from priboot.map.route_path import RoutePath
from priboot.map.town import Town

GOAL_FRACTION = 0.99
GOAL_DISTANCE_M = 10.0


DETECTORS: tuple[type[Detector], ...] = (
    ActorCollisions,
    LayoutCollisions,
    RedLights,
    StopSigns,
    OutsideRouteLanes,
    MinimumSpeed,
    EmergencyVehicleYield,
    ScenarioTimeouts,
    RouteDeviation,
    Blocked,
    RouteTimeout,
)


@dataclass(frozen=True)
class RouteOutcome:
    """What happened on one route, before any rule set scores it."""

    route_id: str
    town: str
    route_length_m: float
    completion_pct: float  # 0-100
    completed: bool
    events: tuple[Infraction, ...]
    duration_game_s: float
    frames: int
    trajectory_m: np.ndarray = field(repr=False)  # (T, 2) ego centre of every Frame
    route_m: np.ndarray = field(repr=False)  # (K, 2) the route's centre line
    scenarios: tuple[ScenarioResult, ...] = ()  # the route's scenarios, in order

    @property
    def end(self) -> InfractionKind | None:
        """The route-ending event, if the route did not simply finish."""
        return next((e.kind for e in self.events if e.kind in ROUTE_ENDING), None)

    @property
    def failure_reason(self) -> str:
        end = self.end
        return FAILURE_REASONS[end] if end is not None else ""


class RouteMonitor:
    def __init__(
        self,
        town: Town,
        path: RoutePath,
        route_id: str,
        edges: tuple[str, ...] | list[str],
        min_speed_reference: str = "leaderboard",
        scenarios: tuple[ScenarioSpan, ...] = (),
    ) -> None:
        self.context = RouteContext(route_id, town, tuple(edges), path, min_speed_reference, scenarios)
        self._detectors = [d(self.context) for d in DETECTORS]
        self.events: list[Infraction] = []
        self.completed = False
        self.ended = False
        self._previous: Frame | None = None
        self._first_time_s: float | None = None
        self._best_progress_m = 0.0
        self._trajectory: list[tuple[float, float]] = []

    def update(self, frame: Frame) -> list[Infraction]:
        """Run every detector on the next Frame; returns the events it raised."""
        if self.ended:
            return []
        if self._first_time_s is None:
            self._first_time_s = frame.time_s
        self._trajectory.append((frame.ego.x_m, frame.ego.y_m))
        self._best_progress_m = max(self._best_progress_m, frame.route.distance_along_m)
        new: list[Infraction] = []
        for detector in self._detectors:
            new.extend(detector.update(frame, self._previous))
        to_go = frame.route.route_length_m - frame.route.distance_along_m
        if frame.route.fraction >= GOAL_FRACTION and to_go <= GOAL_DISTANCE_M:
            self.completed = True
            new = [e for e in new if e.kind not in ROUTE_ENDING]  # reaching the goal wins a tie
        self.ended = self.completed or any(e.kind in ROUTE_ENDING for e in new)
        self.events.extend(new)
        self._previous = frame
        return new

    def timed_out_scenarios(self, events: list[Infraction]) -> list[int]:
        """The scenario indices among `events` that timed out (the world removes their actors)."""
        return [int(e.other_id) for e in events if e.kind is InfractionKind.SCENARIO_TIMEOUT]

    def arrive(self) -> None:
        """The ego reached its route's end where no Frame shows it (SUMO takes a SUMO-driven ego
        off at its last edge's end): the route is complete and the drive ends."""
        self.completed = self.ended = True

    def end(self) -> None:
        """The drive ends now for a reason of the caller's (an env's terminal infraction): later
        frames are not scored."""
        self.ended = True

    def _scenario_results(self, last: Frame | None) -> tuple[ScenarioResult, ...]:
        completed_at_s = last.time_s if self.completed and last is not None else None
        timeouts = next(d for d in self._detectors if isinstance(d, ScenarioTimeouts))
        return timeouts.results(completed_at_s)

    def finish(self) -> RouteOutcome:
        last = self._previous
        for detector in self._detectors:
            self.events.extend(detector.finish(last))
        length = self.context.route_length_m
        completion = 100.0 if self.completed else 100.0 * min(1.0, self._best_progress_m / length) if length else 0.0
        duration = 0.0 if last is None or self._first_time_s is None else last.time_s - self._first_time_s
        return RouteOutcome(
            route_id=self.context.route_id,
            town=self.context.town.name,
            route_length_m=length,
            completion_pct=completion,
            completed=self.completed,
            events=tuple(sorted(self.events, key=lambda e: e.time_s)),
            duration_game_s=duration,
            frames=len(self._trajectory),
            trajectory_m=np.array(self._trajectory, float).reshape(-1, 2),
            route_m=self.context.path.polyline_m,
            scenarios=self._scenario_results(last),
        )
