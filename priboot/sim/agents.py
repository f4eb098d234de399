"""Agents: a Frame in, a command out. `priboot drive --agent NAME` looks them up here."""

from __future__ import annotations

import math
from typing import ClassVar, Protocol

from logs.errors import PribootError
from logs.frame import Frame
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.sim.agent_file import DEFAULT_SENSORS, is_agent_spec, load_agent
from priboot.sim.agent_guard import DEFAULT_AGENT_TIMEOUT_S
from priboot.sim.sensors import EXPERT_SENSORS, PRIVILEGED_SENSORS
from priboot.sim.split_agent import SplitAgent, split_halves
from priboot.sim.vehicle import Command, EgoDriver, SpeedSteer, VehicleParams, pure_pursuit_steer


class Agent(Protocol):
    """What the drive runner needs of a driver.

    `driver` says who moves the ego: EgoDriver.SUMO agents return None from `act` and let
    SUMO's driver model drive; EgoDriver.EXTERNAL agents return a command every step.
    """

    name: ClassVar[str]
    driver: ClassVar[EgoDriver]
    sensors: tuple[str, ...]  # what it observes, for results files (the leaderboard requires them)

    def reset(self, town: Town, path: RoutePath) -> None: ...

    def act(self, frame: Frame) -> Command | None: ...


class Autopilot:
    """SUMO's own driver follows the route: the driver whose logs teach the expert."""

    name: ClassVar[str] = "autopilot"
    driver: ClassVar[EgoDriver] = EgoDriver.SUMO
    sensors: ClassVar[tuple[str, ...]] = PRIVILEGED_SENSORS

    def reset(self, town: Town, path: RoutePath) -> None:
        pass

    def act(self, frame: Frame) -> Command | None:
        return None


class Idle:
    """Never moves: the sanity check of the blocked rule (the route ends after 180 s)."""

    name: ClassVar[str] = "idle"
    driver: ClassVar[EgoDriver] = EgoDriver.EXTERNAL
    sensors: ClassVar[tuple[str, ...]] = ("priboot.none",)

    def reset(self, town: Town, path: RoutePath) -> None:
        pass

    def act(self, frame: Frame) -> Command | None:
        return SpeedSteer(target_speed_mps=0.0, steer=0.0)


class Blind:
    """Follows the route centre line at the speed limit and ignores everything else: lights,
    stop signs, traffic, pedestrians. The sanity check of the infraction detectors.

    Steering is pure pursuit from the rear axle to the point `lookahead` ahead on the route,
    with lookahead = clip(speed x LOOKAHEAD_S, MIN_LOOKAHEAD_M, MAX_LOOKAHEAD_M); the speed
    is the limit of the lane at the ego's place on the route (junction lanes have lower ones).
    """

    name: ClassVar[str] = "blind"
    driver: ClassVar[EgoDriver] = EgoDriver.EXTERNAL
    sensors: ClassVar[tuple[str, ...]] = ("priboot.privileged.route", "priboot.speedometer")
    LOOKAHEAD_S = 0.8
    MIN_LOOKAHEAD_M = 4.0
    MAX_LOOKAHEAD_M = 12.0

    def __init__(self, vehicle: VehicleParams | None = None) -> None:
        self.vehicle = vehicle or VehicleParams()
        self.path: RoutePath | None = None

    def reset(self, town: Town, path: RoutePath) -> None:
        self.path = path

    def act(self, frame: Frame) -> Command | None:
        if self.path is None:
            raise PribootError("the blind agent was not reset onto a route")
        ego, v = frame.ego, self.vehicle
        lookahead = min(self.MAX_LOOKAHEAD_M, max(self.MIN_LOOKAHEAD_M, abs(ego.speed_mps) * self.LOOKAHEAD_S))
        progress = frame.route.distance_along_m
        target = self.path.point_along(progress, lookahead)
        dx, dy = float(target[0]) - ego.x_m, float(target[1]) - ego.y_m
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        steer = pure_pursuit_steer(v, c * dx + s * dy, -s * dx + c * dy)
        return SpeedSteer(target_speed_mps=self.path.speed_limit_at(progress), steer=steer)


AGENTS: dict[str, type] = {a.name: a for a in (Autopilot, Idle, Blind)}


AGENT_NAMES = (*AGENTS, "expert", "labeller")  # these two (torch) are imported only when asked for



def agent_sensors(name: str) -> tuple[str, ...]:
    """The sensors of an agent known by name only (a log's metadata)."""
    if name == "expert":
        return EXPERT_SENSORS
    if name == "labeller":
        return PRIVILEGED_SENSORS
    if is_agent_spec(name):
        return DEFAULT_SENSORS  # its own say otherwise when it is made (the benchmark asks it)
    return AGENTS[name].sensors if name in AGENTS else (f"priboot.log.{name}",)


def takes_checkpoint(name: str) -> bool:
    """Whether agent `name` drives with the expert's network (the expert, or a split with it)."""
    return name == "expert" or "expert" in (split_halves(name) or ())


def agent_argument(name: str, checkpoint: str, agent_config: str) -> str:
    """The file agent `name` is made with: the expert's checkpoint, a user agent's config, or
    "" (make_agent's second argument)."""
    return checkpoint if takes_checkpoint(name) else agent_config if is_agent_spec(name) else ""


def make_agent(name: str, checkpoint: str | None = None, agent_timeout_s: float = DEFAULT_AGENT_TIMEOUT_S) -> Agent:
    """An agent by name (a split driver `speed=A+path=B` too, priboot.sim.split_agent), or a
    user's agent `path/to/agent.py:Name` / `package.module:Name` (priboot.sim.agent_file);
    `checkpoint` is the expert's (default: the shipped one), or the user agent's config, whose
    every call runs under `agent_timeout_s` (priboot.sim.agent_guard)."""
    if is_agent_spec(name):
        return load_agent(name, checkpoint or None, agent_timeout_s)
    halves = split_halves(name)
    if halves is not None:
        speed, path = (make_agent(half, checkpoint if half == "expert" else None) for half in halves)
        return SplitAgent(speed, path)
    if name == "expert":
        from priboot.expert.policy import ExpertAgent

        return ExpertAgent(checkpoint)
    if name == "labeller" and checkpoint is None:
        from priboot.expert.labeller_agent import LabellerAgent

        return LabellerAgent()
    if checkpoint is not None:
        raise PribootError(f"--checkpoint is for the expert agent, not {name!r}")
    try:
        return AGENTS[name]()
    except KeyError:
        raise PribootError(f"unknown agent {name!r}; known agents: {', '.join(sorted(AGENT_NAMES))}, "
                           "or your own: path/to/agent.py:Name or package.module:Name") from None
