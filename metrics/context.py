"""What every detector knows about the drive besides its Frames: the map and the route."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from logs.errors import PribootError
from logs.frame import EgoState, Frame
from metrics.events import Infraction
from priboot.map.route_path import RoutePath
from priboot.map.town import Town

# The time a route may take: a 2 m/s average (lights, queues, stop signs) plus a minute.
BUDGET_S_PER_M = 0.5
BUDGET_EXTRA_S = 60.0
# Whose speed the minimum-speed rule compares the ego with (metrics.traffic_speed).
MIN_SPEED_REFERENCES = ("leaderboard", "flow")


def route_budget_s(route_length_m: float) -> float:
    """Time allowed before the route times out."""
    return route_length_m * BUDGET_S_PER_M + BUDGET_EXTRA_S


# Leaderboard 2.0's obstacle scenarios switch its wrong-direction test off while they run, so an
# ego passing through the opposite lane is not outside its route lanes (metrics.lanes).
OPPOSITE_LANE_KINDS = frozenset({"Accident", "ConstructionObstacle", "HazardAtSideLane", "ParkedObstacle"})


@dataclass(frozen=True)
class ScenarioSpan:
    """A scenario on the route as the scorer sees it (priboot.scenarios places it): its clock
    starts when the ego's progress reaches trigger_m, and it is passed at clear_m."""

    index: int
    kind: str
    trigger_m: float
    clear_m: float
    timeout_s: float

    @property
    def allows_opposite_lane(self) -> bool:
        return self.kind in OPPOSITE_LANE_KINDS

    @classmethod
    def from_dict(cls, index: int, data: dict) -> ScenarioSpan:
        """From a route file's (or a log's route metadata) scenario object."""
        return cls(index, str(data["kind"]), float(data["trigger_m"]), float(data["clear_m"]), float(data["timeout_s"]))


def scenario_spans(route: dict) -> tuple[ScenarioSpan, ...]:
    """The scenarios of a route object as a route file or a log's metadata holds it."""
    return tuple(ScenarioSpan.from_dict(i, item) for i, item in enumerate(route.get("scenarios", [])))


@dataclass(frozen=True)
class RouteContext:
    route_id: str
    town: Town
    edges: tuple[str, ...]
    path: RoutePath
    min_speed_reference: str = "leaderboard"  # metrics.traffic_speed: "leaderboard" or "flow"
    scenarios: tuple[ScenarioSpan, ...] = ()

    def __post_init__(self) -> None:
        if self.min_speed_reference not in MIN_SPEED_REFERENCES:
            raise PribootError(
                f"unknown minimum-speed reference {self.min_speed_reference!r}; "
                f"known: {', '.join(MIN_SPEED_REFERENCES)}"
            )

    @property
    def route_length_m(self) -> float:
        return self.path.length_m

    @property
    def budget_s(self) -> float:
        return route_budget_s(self.route_length_m)

    @cached_property
    def _next_edge(self) -> dict[str, str]:
        return {a: b for a, b in zip(self.edges, self.edges[1:], strict=False)}

    def next_edge(self, edge_id: str) -> str | None:
        """The route's edge after edge_id (None at the end or off the route)."""
        return self._next_edge.get(edge_id)


def ego_pose(ego: EgoState) -> np.ndarray:
    return np.array([ego.x_m, ego.y_m, ego.yaw_rad])


def ego_extent_m(ego: EgoState) -> np.ndarray:
    return np.array([ego.length_m, ego.width_m])


class Detector:
    """One family of infractions over a drive's Frames, in order. `update` sees each Frame with
    the one before it; `finish` gives what is known only at the end of the drive."""

    def __init__(self, context: RouteContext) -> None:
        self.context = context

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        raise NotImplementedError

    def finish(self, last: Frame | None) -> list[Infraction]:
        return []
