"""The drive runner: one agent over a route in the live world, scored as it drives.

Every Frame goes through the route monitor (metrics) before the agent acts on it, so the drive
ends exactly where the leaderboard's would: route completed, deviated, blocked or timed out.
The Frames seen by the monitor are those handed to `on_frame` (and so written to a log), which
is why a replayed log scores exactly as the live drive did.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from logs.frame import Frame
from metrics.context import scenario_spans
from metrics.monitor import RouteMonitor, RouteOutcome
from priboot.map.town import Town
from priboot.sim.agents import Agent
from priboot.sim.drivers import DriverProfile
from priboot.sim.routes import Route, route_to_dict
from priboot.sim.world import World, WorldConfig


@dataclass(frozen=True)
class DriveResult:
    route_id: str
    town: str
    density: str
    outcome: RouteOutcome
    teleports: int
    duration_system_s: float

    @property
    def route_length_m(self) -> float:
        return self.outcome.route_length_m

    @property
    def completion_pct(self) -> float:
        return self.outcome.completion_pct

    @property
    def duration_s(self) -> float:
        return self.outcome.duration_game_s

    @property
    def frames(self) -> int:
        return self.outcome.frames

    @property
    def finished(self) -> bool:
        return self.outcome.completed

    @property
    def end_reason(self) -> str:
        """ "completed", or the route-ending event's leaderboard name (route_dev, vehicle_blocked, route_timeout)."""
        end = self.outcome.end
        return "completed" if self.outcome.completed else (end.value if end is not None else "ended")


def drive_route(
    town: Town,
    route: Route,
    agent: Agent,
    config: WorldConfig | None = None,
    on_frame: Callable[[Frame], None] | None = None,
    profile: DriverProfile | None = None,
    frame_view: Callable[[Frame], Frame] | None = None,
    min_speed_reference: str = "leaderboard",
) -> DriveResult:
    """Drive one route. `frame_view` maps each world Frame to the Frame that the agent, the
    monitor and `on_frame` see (the recorder's human-style lateral wander);
    `min_speed_reference` is the scoring rule set's (metrics.rules)."""
    started = time.perf_counter()
    with World(town, route, agent.driver, config, profile) as world:
        agent.reset(town, world.path)
        attach = getattr(agent, "attach_world", None)  # privileged agents (the labeller) read the world itself
        if attach is not None:
            attach(world)
        spans = scenario_spans(route_to_dict(route))
        monitor = RouteMonitor(town, world.path, route.id, route.edges, min_speed_reference, spans)
        while True:
            frame = world.frame()
            if frame_view is not None:
                frame = frame_view(frame)
            for index in monitor.timed_out_scenarios(monitor.update(frame)):
                world.abandon_scenario(index)
            if on_frame is not None:
                on_frame(frame)
            if monitor.ended:
                break
            world.step(agent.act(frame))
            if world.ego_arrived:  # SUMO took the ego off at its route's end
                break
        return DriveResult(
            route_id=route.id,
            town=town.name,
            density=route.density,
            outcome=monitor.finish(),
            teleports=world.ego_teleports,
            duration_system_s=time.perf_counter() - started,
        )
