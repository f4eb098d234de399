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
from priboot.expert.labels import MOMENT_MOVING_MPS, DriverModelLabeller
from priboot.expert.path import PATH_POINTS
from priboot.expert.policy import ExpertAgent
from priboot.expert.samples import SPEED_PROFILE_TIMES_S, TARGET_SPEED_INDEX, Samples, compress_raster
from priboot.map.town import Town
from priboot.scenarios.base import active_kind
from priboot.sim.routes import Route
from priboot.sim.world import World, WorldConfig


@dataclass(frozen=True)
class Rollout:
    outcome: RouteOutcome
    samples: Samples
    moments: tuple[str, ...] = ()  # per sample: its rare moment (sample_moment) or ""


def rollout(
    town: Town, route: Route, agent: ExpertAgent, every: int = 2, config: WorldConfig | None = None,
    moment_weight: float = 1.0,
) -> Rollout:  # fmt: skip
    """The expert drives `route`; every `every`-th frame becomes a sample labelled by the driver
    model. Samples at a rare moment (`sample_moment`) weigh `moment_weight` in the loss."""
    rasters, meas, offsets, speeds, moments, stops = [], [], [], [], [], []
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
                in_scenario = bool(active_kind(route.scenarios, frame.route.distance_along_m))
                moments.append(sample_moment(labeller.moment, in_scenario, frame.ego.speed_mps,
                                             float(speed_profile[TARGET_SPEED_INDEX]), path_offsets))  # fmt: skip
                rasters.append(compress_raster(raster))
                meas.append(measurement)
                offsets.append(path_offsets)
                speeds.append(speed_profile)
                stops.append(labeller.stop_m)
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
        np.array(stops, np.float32).reshape(n),
    )
    return Rollout(monitor.finish(), samples, tuple(moments))


CORRECTION_MPS = 1.0  # a label this far from the car's speed is the teacher correcting it
DETOUR_OFFSET_M = 0.5  # a path this far off the centre line: a detour (or a recovery)


def sample_moment(context: str, in_scenario: bool, speed_mps: float, target_mps: float, offsets_m: np.ndarray) -> str:
    """The rare moment a round's sample is made at, or "" for plain driving:
    - moving (over labels.MOMENT_MOVING_MPS), what the teacher's label is about: a stop ahead, a
      slower leader closing, a pedestrian, a detour (`labels.MOMENTS`);
    - "start" / "brake": the label's target speed CORRECTION_MPS above or below the car's (the
      teacher saying go where the expert stands or crawls, or slow where it does not);
    - "detour": the labelled path DETOUR_OFFSET_M or more off the centre line;
    - "scenario": moving in a scenario's stretch.
    Standing still where the teacher stands too is plain: a blocked expert stands for minutes."""
    moving = speed_mps > MOMENT_MOVING_MPS
    if context and moving:
        return context
    if target_mps - speed_mps > CORRECTION_MPS:
        return "start"
    if speed_mps - target_mps > CORRECTION_MPS:
        return "brake"
    if float(np.abs(offsets_m).max(initial=0.0)) >= DETOUR_OFFSET_M:
        return "detour"
    return "scenario" if in_scenario and moving else ""


def moment_shares(moments: list[str], weights: np.ndarray) -> dict[str, dict[str, float]]:
    """Each moment's share of the samples and of the loss's weight (plain driving as "plain")."""
    total = float(weights.sum()) or 1.0
    out = {}
    for kind in sorted(set(moments)):
        mask = np.array([m == kind for m in moments])
        share = float(weights[mask].sum()) / total
        out[kind or "plain"] = {"samples": round(float(mask.mean()), 4), "weight": round(share, 4)}
    return out
