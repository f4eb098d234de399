"""Split drivers, for diagnosis: one agent gives the target speed, another the path.

`speed=expert+path=labeller` drives with the expert network's target speed and the labeller's
steering (its path through the shared controller). Which half of a driver loses its points
shows in the benchmark rows of the two splits beside the whole drivers: the network's speed
with the teacher's path isolates the speed head, the teacher's speed with the network's path
the path head. Both halves see every frame (their histories and memories stay whole); the
command takes the target speed of one and the steer of the other.
"""

from __future__ import annotations

import re
from typing import Any, ClassVar

from logs.errors import PribootError
from logs.frame import Frame
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.sim.vehicle import Command, EgoDriver, SpeedSteer

SPLIT_HALVES = ("expert", "labeller", "blind")  # agents that drive the ego themselves and say both halves
_SPLIT = re.compile(r"speed=(?P<speed>[a-z]+)\+path=(?P<path>[a-z]+)")


def split_halves(name: str) -> tuple[str, str] | None:
    """(speed agent, path agent) of a split driver's name `speed=A+path=B`, or None when `name`
    is not one; a split of agents that cannot be split is a one-line error."""
    match = _SPLIT.fullmatch(name)
    if match is None:
        if name.startswith("speed=") or "+path=" in name:
            raise PribootError(f"a split driver is written speed=A+path=B with A, B in {', '.join(SPLIT_HALVES)}; "
                               f"got {name!r}")  # fmt: skip
        return None
    halves = match["speed"], match["path"]
    for half in halves:
        if half not in SPLIT_HALVES:
            raise PribootError(f"split driver {name!r}: {half!r} cannot give a half; use {', '.join(SPLIT_HALVES)}")
    if halves[0] == halves[1]:
        raise PribootError(f"split driver {name!r} takes both halves from one agent: drive {halves[0]!r} itself")
    return halves


class SplitAgent:
    """The target speed of `speed_agent` and the steer of `path_agent`, each acting on every frame."""

    driver: ClassVar[EgoDriver] = EgoDriver.EXTERNAL

    def __init__(self, speed_agent: Any, path_agent: Any) -> None:
        for agent in (speed_agent, path_agent):
            if agent.driver is not EgoDriver.EXTERNAL:
                raise PribootError(f"agent {agent.name!r} does not drive the ego itself: it cannot give a half")
        self.speed_agent, self.path_agent = speed_agent, path_agent
        self.name = f"speed={speed_agent.name}+path={path_agent.name}"
        self.sensors = tuple(dict.fromkeys((*speed_agent.sensors, *path_agent.sensors)))

    def reset(self, town: Town, path: RoutePath) -> None:
        self.speed_agent.reset(town, path)
        self.path_agent.reset(town, path)

    def attach_world(self, world: Any) -> None:
        for agent in (self.speed_agent, self.path_agent):
            attach = getattr(agent, "attach_world", None)
            if attach is not None:
                attach(world)

    def act(self, frame: Frame) -> Command | None:
        speed, path = self.speed_agent.act(frame), self.path_agent.act(frame)
        if not isinstance(speed, SpeedSteer) or not isinstance(path, SpeedSteer):
            raise PribootError(f"split driver {self.name}: both halves must give speed-steer commands")
        return SpeedSteer(speed.target_speed_mps, path.steer)
