"""The scenario director: runs a route's scenarios in the world as the ego drives.

Each step the world hands it the ego's state and route progress. A scenario starts when the
progress reaches its trigger and is directed every step after, until the ego passes its clearing
point (its actors stay: a passed broken-down car still stands) or it is abandoned (the scorer
timed it out: its actors are removed, so the route can go on, as in Leaderboard 2.0).
"""

from __future__ import annotations

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios import KINDS
from priboot.scenarios.base import ScenarioKind, ScenarioSpec, Stage


class ScenarioDirector:
    def __init__(self, specs: tuple[ScenarioSpec, ...], town: Town, path: RoutePath, stage: Stage) -> None:
        self.scenarios: list[ScenarioKind] = [
            KINDS[spec.kind](spec, town, path, stage, index) for index, spec in enumerate(specs)
        ]
        self._placed = [False] * len(specs)
        self._started = [False] * len(specs)
        self._finished = [False] * len(specs)

    def update(self, ego: EgoState, progress_m: float) -> None:
        for i, scenario in enumerate(self.scenarios):
            if self._finished[i]:
                continue
            if not self._placed[i] and (scenario.static or progress_m >= scenario.spec.trigger_m):
                self._placed[i] = True
                scenario.start(ego, progress_m)
            if not self._started[i]:
                if progress_m < scenario.spec.trigger_m:
                    continue
                self._started[i] = True
            scenario.update(ego, progress_m)
            if progress_m >= scenario.spec.clear_m:
                self._finished[i] = True

    def abandon(self, index: int) -> None:
        """The ego timed scenario `index` out: its actors go."""
        if 0 <= index < len(self.scenarios):
            self.scenarios[index].stop()
            self._finished[index] = True
