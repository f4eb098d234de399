"""Scenarios: the CARLA Leaderboard 2.0 kinds of trouble, placed on routes and driven by SUMO.

One module per kind; `KINDS` looks them up by their LB2.0 name (or an alias); `director` runs a
route's scenarios in the world; `spec` reads and writes them in route files.
"""

from __future__ import annotations

from priboot.scenarios.accident import Accident
from priboot.scenarios.base import ScenarioKind, ScenarioSpec
from priboot.scenarios.construction import ConstructionObstacle
from priboot.scenarios.cut_in import StaticCutIn
from priboot.scenarios.emergency_vehicle import YieldToEmergencyVehicle
from priboot.scenarios.hard_brake import HardBreakRoute
from priboot.scenarios.parking_exit import ParkingExit
from priboot.scenarios.pedestrian_crossing import DynamicObjectCrossing
from priboot.scenarios.red_light_runner import OppositeVehicleRunningRedLight, OppositeVehicleTakingPriority

SCENARIO_KINDS: tuple[type[ScenarioKind], ...] = (
    Accident,
    ConstructionObstacle,
    DynamicObjectCrossing,
    HardBreakRoute,
    OppositeVehicleRunningRedLight,
    OppositeVehicleTakingPriority,
    ParkingExit,
    StaticCutIn,
    YieldToEmergencyVehicle,
)
KINDS: dict[str, type[ScenarioKind]] = {name: kind for kind in SCENARIO_KINDS for name in (kind.name, *kind.aliases)}

__all__ = ["KINDS", "SCENARIO_KINDS", "ScenarioKind", "ScenarioSpec"]
