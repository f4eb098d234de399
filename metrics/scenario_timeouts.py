"""Scenario timeouts (Leaderboard 2.0): an ego that has not passed a scenario within its time
budget from the trigger gets one `scenario_timeouts` event (penalty 0.70 in lb2). The live world
removes that scenario's actors when it sees the event, so the route goes on.

Computed from the Frames' route progress and the route's scenario spans alone, so a replayed log
scores as the live drive did.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from logs.frame import SCENARIO_ACTOR_PREFIX, Frame
from metrics.context import Detector, RouteContext
from metrics.events import Infraction, InfractionKind


@dataclass(frozen=True)
class ScenarioResult:
    """How one scenario of a drive went: when the ego reached its trigger and its clearing point
    (None: never), whether it timed out, and whether any of its actors ever showed in the Frames
    (`scenario<index>-...`: a scenario that was never staged is not passed, however the ego drove)."""

    index: int
    kind: str
    triggered_s: float | None
    cleared_s: float | None
    timed_out: bool
    staged: bool = True

    @property
    def passed(self) -> bool:
        return self.cleared_s is not None and not self.timed_out and self.staged


class ScenarioTimeouts(Detector):
    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._started_s: dict[int, float] = {}
        self._cleared_s: dict[int, float] = {}
        self._timed_out: set[int] = set()
        self._done: set[int] = set()
        self._staged: set[int] = set()  # scenarios whose actors a Frame showed

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        events = []
        progress_m = frame.route.distance_along_m
        if self.context.scenarios and len(frame.actors):
            for actor_id in frame.actors.ids[np.char.startswith(frame.actors.ids, SCENARIO_ACTOR_PREFIX)]:
                index = str(actor_id)[len(SCENARIO_ACTOR_PREFIX) :].partition("-")[0]
                if index.isdigit():
                    self._staged.add(int(index))
        for span in self.context.scenarios:
            if span.index in self._done:
                continue
            if span.index not in self._started_s:
                if progress_m < span.trigger_m:
                    continue
                self._started_s[span.index] = frame.time_s
            if progress_m >= span.clear_m:
                self._done.add(span.index)
                self._cleared_s[span.index] = frame.time_s
            elif frame.time_s - self._started_s[span.index] >= span.timeout_s:
                self._done.add(span.index)
                self._timed_out.add(span.index)
                description = (
                    f"scenario {span.kind} (#{span.index}) not passed within {span.timeout_s:.0f} s of its trigger "
                    f"at {span.trigger_m:.0f} m"
                )
                kind = InfractionKind.SCENARIO_TIMEOUT
                events.append(
                    Infraction.at_ego(frame, kind, description, other_id=str(span.index), other_class=span.kind)
                )
        return events

    def results(self, completed_at_s: float | None = None) -> tuple[ScenarioResult, ...]:
        """Each scenario's result; `completed_at_s`: when the route was completed, which clears a
        scenario under way whose clearing point lies in the last metres (the drive ends there)."""
        results = []
        for s in self.context.scenarios:
            cleared = self._cleared_s.get(s.index)
            timed_out = s.index in self._timed_out
            if cleared is None and not timed_out and s.index in self._started_s and completed_at_s is not None:
                cleared = completed_at_s
            results.append(ScenarioResult(s.index, s.kind, self._started_s.get(s.index), cleared, timed_out,
                                          s.index in self._staged))  # fmt: skip
        return tuple(results)
