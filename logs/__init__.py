"""Drive records: the Frame schema (and, later, MCAP logs). Imports nothing from other rooms."""

from logs.errors import PribootError
from logs.frame import (
    ACTOR_CLASS_NAMES,
    ActorClass,
    Actors,
    EgoState,
    Frame,
    RouteProgress,
    SignalLinks,
    SignalState,
    signal_state_from_sumo,
)

__all__ = [
    "ACTOR_CLASS_NAMES",
    "ActorClass",
    "Actors",
    "EgoState",
    "Frame",
    "PribootError",
    "RouteProgress",
    "SignalLinks",
    "SignalState",
    "signal_state_from_sumo",
]
