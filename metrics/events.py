"""Infractions as typed events. Leaderboard message strings are rendered only when a results
file is written (metrics.results), never parsed back."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from logs.frame import Frame


class InfractionKind(StrEnum):
    """What went wrong. The value is the key of the CARLA Leaderboard 2.0 results file."""

    COLLISION_PEDESTRIAN = "collisions_pedestrian"
    COLLISION_VEHICLE = "collisions_vehicle"
    COLLISION_LAYOUT = "collisions_layout"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_infraction"
    OUTSIDE_ROUTE_LANES = "outside_route_lanes"
    MIN_SPEED = "min_speed_infractions"
    YIELD_EMERGENCY_VEHICLE = "yield_emergency_vehicle_infractions"
    SCENARIO_TIMEOUT = "scenario_timeouts"
    ROUTE_DEVIATION = "route_dev"
    VEHICLE_BLOCKED = "vehicle_blocked"
    ROUTE_TIMEOUT = "route_timeout"


# Events that end the route; they carry no penalty factor (the lost completion is the cost).
ROUTE_ENDING = frozenset({InfractionKind.ROUTE_DEVIATION, InfractionKind.VEHICLE_BLOCKED, InfractionKind.ROUTE_TIMEOUT})

# The leaderboard's "Failed - <reason>" status for each route-ending event.
FAILURE_REASONS = {
    InfractionKind.ROUTE_DEVIATION: "Agent deviated from the route",
    InfractionKind.VEHICLE_BLOCKED: "Agent got blocked",
    InfractionKind.ROUTE_TIMEOUT: "Agent timed out",
}


@dataclass(frozen=True)
class Infraction:
    """One infraction at one instant and place.

    other_id / other_class: the actor involved ("" when none; other_class "layout" for the map).
    percentage: outside-route-lanes share of the completed route, or the ego's mean speed as a
    share of the surrounding traffic's (minimum speed); None for counted events.
    distance_m: metres driven outside the route lanes (outside-route-lanes only).
    """

    kind: InfractionKind
    time_s: float
    x_m: float
    y_m: float
    description: str
    other_id: str = ""
    other_class: str = ""
    percentage: float | None = None
    distance_m: float | None = None

    @classmethod
    def at_ego(cls, frame: Frame, kind: InfractionKind, description: str, **details: Any) -> Infraction:
        """An event at the ego's place and time in `frame`."""
        return cls(kind, frame.time_s, frame.ego.x_m, frame.ego.y_m, description, **details)

    def leaderboard_message(self) -> str:
        """The message the leaderboard writes for this event (its tools parse some of them)."""
        at = f"(x={self.x_m:.3f}, y={self.y_m:.3f}, z=0.0)"
        k = InfractionKind
        if self.kind in (k.COLLISION_PEDESTRIAN, k.COLLISION_VEHICLE, k.COLLISION_LAYOUT):
            kind = self.other_class or "static"
            return f"Agent collided against object with type={kind} and id={self.other_id or 0} at {at}"
        if self.kind is k.RED_LIGHT:
            return f"Agent ran a red light {self.other_id} at {at}"
        if self.kind is k.STOP_SIGN:
            return f"Agent ran a stop with id={self.other_id} at {at}"
        if self.kind is k.OUTSIDE_ROUTE_LANES:
            # The 9th word must be the metres: the leaderboard's global statistics parse it.
            return (
                f"Agent went outside its route lanes for about {round(self.distance_m or 0.0, 3)} meters "
                f"({round(self.percentage or 0.0, 2)}% of the completed route)"
            )
        if self.kind is k.MIN_SPEED:
            return f"Average speed is {round(self.percentage or 0.0, 2)}% of the surrounding traffic's one"
        if self.kind is k.YIELD_EMERGENCY_VEHICLE:
            return "Agent failed to yield to an emergency vehicle"
        if self.kind is k.SCENARIO_TIMEOUT:
            return "Agent timed out a scenario"
        if self.kind is k.ROUTE_DEVIATION:
            return f"Agent deviated from the route at {at}"
        if self.kind is k.VEHICLE_BLOCKED:
            return f"Agent got blocked at {at}"
        return "Route timeout."

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "kind": self.kind.value}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Infraction:
        return cls(**{**data, "kind": InfractionKind(data["kind"])})
