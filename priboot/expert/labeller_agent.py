"""The labeller as a driver: `priboot drive --agent labeller` (and `benchmark --agent labeller`).

The privileged labeller of the bootstrapping rounds (priboot.expert.labels: what SUMO's driver
model would do, from privileged state, never from the scorer) follows its own labels through
the expert's own controllers: its target speed into the car's speed loop (floored as the
expert's), its waypoints into pure pursuit. A teacher is worth imitating only as far as it
drives well itself; this is how that is measured, on the same routes as the expert.
"""

from __future__ import annotations

from typing import ClassVar

from logs.errors import PribootError
from logs.frame import Frame
from priboot.expert.labels import DriverModelLabeller
from priboot.expert.policy import STOP_BELOW_MPS, steer_to_waypoints
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.sim.sensors import PRIVILEGED_SENSORS
from priboot.sim.vehicle import SpeedSteer, VehicleParams
from priboot.sim.world import EgoDriver, World

# Pure pursuit cuts corners by an amount that grows with the lookahead: on 8 grid routes the
# labeller's exact centre-line waypoints gave 1.77 layout collisions per km at 0.9 s (the
# expert's) and 0.25 at 0.45 s (FIELD-NOTES).
LOOKAHEAD_S = 0.45


class LabellerAgent:
    name: ClassVar[str] = "labeller"
    driver: ClassVar[EgoDriver] = EgoDriver.EXTERNAL
    sensors: ClassVar[tuple[str, ...]] = PRIVILEGED_SENSORS

    def __init__(self, vehicle: VehicleParams | None = None, lookahead_s: float = LOOKAHEAD_S) -> None:
        self.vehicle, self.lookahead_s = vehicle or VehicleParams(), lookahead_s
        self.town: Town | None = None
        self.path: RoutePath | None = None
        self.labeller: DriverModelLabeller | None = None

    def reset(self, town: Town, path: RoutePath) -> None:
        self.town, self.path, self.labeller = town, path, None

    def attach_world(self, world: World) -> None:
        """The runner hands privileged agents their world (the labeller asks SUMO's driver model)."""
        if self.town is None or self.path is None:
            raise PribootError("the labeller agent was not reset onto a route")
        self.labeller = DriverModelLabeller(world, self.town, self.path)

    def act(self, frame: Frame) -> SpeedSteer:
        if self.labeller is None:
            raise PribootError("the labeller agent drives only in a live world (priboot drive, generate, benchmark)")
        waypoints, target = self.labeller.label(frame)
        speed = max(0.0, target) if target >= STOP_BELOW_MPS else 0.0
        return SpeedSteer(speed, steer_to_waypoints(waypoints, frame.ego.speed_mps, self.vehicle, self.lookahead_s))
