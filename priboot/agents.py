"""Agents: a Frame in, a command out. `priboot drive --agent NAME` looks them up here."""

from __future__ import annotations

from typing import ClassVar, Protocol

from logs.errors import PribootError
from logs.frame import Frame
from priboot.route_path import RoutePath
from priboot.town import Town
from priboot.vehicle import Command
from priboot.world import EgoDriver


class Agent(Protocol):
    """What the drive runner needs of a driver.

    `driver` says who moves the ego: EgoDriver.SUMO agents return None from `act` and let
    SUMO's driver model drive; EgoDriver.EXTERNAL agents return a command every step.
    """

    name: ClassVar[str]
    driver: ClassVar[EgoDriver]

    def reset(self, town: Town, path: RoutePath) -> None: ...

    def act(self, frame: Frame) -> Command | None: ...


class Autopilot:
    """SUMO's own driver follows the route: the driver whose logs teach the expert."""

    name: ClassVar[str] = "autopilot"
    driver: ClassVar[EgoDriver] = EgoDriver.SUMO

    def reset(self, town: Town, path: RoutePath) -> None:
        pass

    def act(self, frame: Frame) -> Command | None:
        return None


AGENTS: dict[str, type] = {Autopilot.name: Autopilot}


def make_agent(name: str) -> Agent:
    try:
        return AGENTS[name]()
    except KeyError:
        raise PribootError(f"unknown agent {name!r}; known agents: {', '.join(sorted(AGENTS))}") from None
