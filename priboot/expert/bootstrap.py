"""DAgger-style bootstrapping: the expert drives, the driver model labels what it sees.

One rollout drives a route in the live world with the current expert (the ego externally
driven), scores it with the route monitor as any drive is scored, and turns every
`SampleConfig.every`-th Frame into a sample: the BEV the expert saw, its measurements, and
the driver model's path offsets and target speed for that state (priboot.expert.labels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metrics.monitor import RouteMonitor, RouteOutcome
from priboot.expert.labels import DriverModelLabeller
from priboot.expert.path import PATH_POINTS
from priboot.expert.policy import ExpertAgent
from priboot.expert.samples import SPEED_PROFILE_TIMES_S, Samples, compress_raster
from priboot.map.town import Town
from priboot.scenarios.base import active_kind
from priboot.sim.routes import Route
from priboot.sim.world import World, WorldConfig


@dataclass(frozen=True)
class Rollout:
    outcome: RouteOutcome
    samples: Samples
    moments: tuple[str, ...] = ()  # per sample: its rare moment (labels.MOMENTS, "scenario") or ""


def rollout(
    town: Town, route: Route, agent: ExpertAgent, every: int = 2, config: WorldConfig | None = None,
    moment_weight: float = 1.0,
) -> Rollout:  # fmt: skip
    """The expert drives `route`; every `every`-th frame becomes a sample labelled by the driver
    model. Samples at a rare moment (a stop within 30 m, a slower leader closing, a pedestrian it
    slows for, a detour, or inside a scenario's stretch) weigh `moment_weight` in the loss."""
    rasters, meas, offsets, speeds, moments = [], [], [], [], []
    with World(town, route, agent.driver, config) as world:
        agent.reset(town, world.path)
        labeller = DriverModelLabeller(world, town, world.path)
        monitor = RouteMonitor(town, world.path, route.id, route.edges)
        step = 0
        while True:
            frame = world.frame()
            monitor.update(frame)
            if monitor.ended:
                break
            command = agent.act(frame)
            if step % every == 0 and agent.last is not None:
                path_offsets, speed_profile = labeller.label(frame)
                raster, measurement, _ = agent.last
                in_scenario = active_kind(route.scenarios, frame.route.distance_along_m)
                moments.append("scenario" if in_scenario else labeller.moment)
                rasters.append(compress_raster(raster))
                meas.append(measurement)
                offsets.append(path_offsets)
                speeds.append(speed_profile)
            world.step(command)
            step += 1
            if world.ego_arrived:
                break
    n = len(rasters)
    samples = Samples(
        rasters,
        np.array(meas, np.float32).reshape(n, -1),
        np.array(offsets, np.float32).reshape(n, PATH_POINTS),
        np.array(speeds, np.float32).reshape(n, len(SPEED_PROFILE_TIMES_S)),
        np.array([moment_weight if m else 1.0 for m in moments], np.float32).reshape(n),
        np.zeros(n, bool),
        np.zeros((n, 2), np.float32),
    )
    return Rollout(monitor.finish(), samples, tuple(moments))


def moment_shares(moments: list[str], weights: np.ndarray) -> dict[str, dict[str, float]]:
    """Each moment's share of the samples and of the loss's weight (plain driving as "plain")."""
    total = float(weights.sum()) or 1.0
    out = {}
    for kind in sorted(set(moments)):
        mask = np.array([m == kind for m in moments])
        share = float(weights[mask].sum()) / total
        out[kind or "plain"] = {"samples": round(float(mask.mean()), 4), "weight": round(share, 4)}
    return out
