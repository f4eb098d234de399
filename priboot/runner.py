"""The drive runner: one agent over routes in the live world, one World at a time."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from logs.frame import Frame
from priboot.agents import Agent
from priboot.drivers import DriverProfile
from priboot.routes import Route
from priboot.town import Town
from priboot.world import World, WorldConfig

GOAL_FRACTION = 0.99  # as the leaderboard: a route counts as done at >= 99 % ...
GOAL_DISTANCE_M = 10.0  # ... and within 10 m of its end


def route_budget_s(route_length_m: float) -> float:
    """Time allowed for a route: a 2 m/s average plus a minute for lights and queues."""
    return route_length_m / 2.0 + 60.0


@dataclass(frozen=True)
class DriveResult:
    route_id: str
    town: str
    density: str
    route_length_m: float
    distance_m: float  # route progress reached
    duration_s: float
    finished: bool
    end_reason: str  # "arrived" | "timeout"
    teleports: int
    frames: int

    @property
    def completion_pct(self) -> float:
        return 100.0 * min(1.0, self.distance_m / self.route_length_m) if self.route_length_m else 0.0


def drive_route(
    town: Town,
    route: Route,
    agent: Agent,
    config: WorldConfig | None = None,
    on_frame: Callable[[Frame], None] | None = None,
    profile: DriverProfile | None = None,
) -> DriveResult:
    with World(town, route, agent.driver, config, profile) as world:
        agent.reset(town, world.path)
        budget_s = route_budget_s(world.path.length_m)
        frames, progress, reason = 0, 0.0, "timeout"
        while world.time_s < budget_s:
            frame = world.frame()
            frames += 1
            progress = frame.route.distance_along_m
            if on_frame is not None:
                on_frame(frame)
            to_go = frame.route.route_length_m - progress
            if frame.route.fraction >= GOAL_FRACTION and to_go <= GOAL_DISTANCE_M:
                progress, reason = frame.route.route_length_m, "arrived"
                break
            world.step(agent.act(frame))
            if world.ego_arrived:
                progress, reason = world.path.length_m, "arrived"
                break
        return DriveResult(
            route_id=route.id,
            town=town.name,
            density=route.density,
            route_length_m=world.path.length_m,
            distance_m=progress,
            duration_s=world.time_s,
            finished=reason == "arrived",
            end_reason=reason,
            teleports=world.ego_teleports,
            frames=frames,
        )
