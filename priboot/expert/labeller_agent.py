"""The labeller as a driver: `priboot drive --agent labeller` (and `benchmark --agent labeller`).

The privileged labeller of the bootstrapping rounds (priboot.expert.labels: what SUMO's driver
model would do, from privileged state, never from the scorer) follows its own labels through
the expert's own controllers: its target speed into the car's speed loop (floored as the
expert's), its path (its lateral offsets on the route's centre line, priboot.expert.path) into
the expert's steering (priboot.expert.policy.steer_along_path, with the same STEERING). A teacher
is worth imitating only as far as it drives well itself; this is how that is measured, on the
same routes as the expert.
"""

from __future__ import annotations

from typing import ClassVar

from logs.errors import PribootError
from logs.frame import Frame
from priboot.expert.labels import DriverModelLabeller
from priboot.expert.path import compose_path, route_points_ego
from priboot.expert.policy import LOOKAHEAD_S, STEERING, steer_along_path
from priboot.expert.samples import TARGET_SPEED_INDEX
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.sim.sensors import PRIVILEGED_SENSORS
from priboot.sim.vehicle import SpeedSteer, VehicleParams
from priboot.sim.world import EgoDriver, World

# The driver model's own target reaches 0 at its stop lines; a crawl below this is a stop.
LABEL_STOP_BELOW_MPS = 0.5


class LabellerAgent:
    name: ClassVar[str] = "labeller"
    driver: ClassVar[EgoDriver] = EgoDriver.EXTERNAL
    sensors: ClassVar[tuple[str, ...]] = PRIVILEGED_SENSORS

    def __init__(self, vehicle: VehicleParams | None = None, lookahead_s: float = LOOKAHEAD_S) -> None:
        self.vehicle, self.lookahead_s = vehicle or VehicleParams(), lookahead_s
        self.steering = STEERING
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
        offsets, profile = self.labeller.label(frame)
        target = float(profile[TARGET_SPEED_INDEX])
        ego = frame.ego
        assert self.path is not None  # reset before attach_world
        route = route_points_ego(self.path, frame.route.distance_along_m, ego.x_m, ego.y_m, ego.yaw_rad)
        speed = max(0.0, target) if target >= LABEL_STOP_BELOW_MPS else 0.0
        path = compose_path(route, offsets)
        wheels = ego.steer_rad if self.steering == "rollout" else None
        steer = steer_along_path(path, ego.speed_mps, self.vehicle, self.lookahead_s, steer_rad=wheels)
        return SpeedSteer(speed, steer)
