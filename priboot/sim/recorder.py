"""Record human-style driving logs: SUMO's driver with a sampled profile, one MCAP log per route."""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from logs.frame import Frame
from logs.mcap_log import LOG_SUFFIX, LogMetadata, LogWriter
from priboot import __version__
from priboot.bev.config import preset
from priboot.foxglove.scene import SceneChannels
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.sim.agents import Agent, Autopilot
from priboot.sim.drivers import DriverProfile, LateralWander, sample_profile
from priboot.sim.routes import Route, route_file_name, route_to_dict
from priboot.sim.runner import DriveResult, drive_route
from priboot.sim.worker_state import worker_state
from priboot.sim.world import WorldConfig


@dataclass(frozen=True)
class RecordedLog:
    path: Path
    frames: int
    result: DriveResult
    profile: DriverProfile


def with_lateral_offset(frame: Frame, offset_m: float) -> Frame:
    """Shift the ego across its heading (positive = left)."""
    if offset_m == 0.0:
        return frame
    yaw = frame.ego.yaw_rad
    ego = replace(frame.ego, x_m=frame.ego.x_m - offset_m * math.sin(yaw), y_m=frame.ego.y_m + offset_m * math.cos(yaw))
    return replace(frame, ego=ego, route=replace(frame.route, lateral_offset_m=frame.route.lateral_offset_m + offset_m))


def profile_for(seed: int, index: int) -> DriverProfile:
    """The profile of the index-th log of a recording seeded with `seed`."""
    return sample_profile(np.random.default_rng([seed, index]))


def drive_metadata(
    town: Town, route: Route, agent: str, config: WorldConfig, source: str, profile: DriverProfile | None = None
) -> LogMetadata:
    """What a log says about a drive of `route` by `agent`."""
    return LogMetadata(
        town=town.name,
        network_hash=town.network_hash,
        route=route_to_dict(route),
        density=route.density,
        seed=route.seed,
        step_length_s=config.step_length_s,
        agent=agent,
        priboot_version=__version__,
        driver_profile=asdict(profile) if profile is not None else {},
        source=source,
    )


def record_drive(
    town: Town,
    route: Route,
    agent: Agent,
    path: Path,
    config: WorldConfig | None = None,
    min_speed_reference: str = "leaderboard",
) -> DriveResult:
    """Drive a route with any agent and write the drive as a closed-loop log."""
    config = config or WorldConfig()
    with LogWriter(path, drive_metadata(town, route, agent.name, config, "closed-loop")) as writer:
        return drive_route(town, route, agent, config, on_frame=writer.write, min_speed_reference=min_speed_reference)


@dataclass(frozen=True)
class SceneOptions:
    """Foxglove scene channels in recorded logs (`priboot logs record --foxglove`)."""

    bev_preset: str | None = "default"  # the BEV drawn into /foxglove/bev; None: no image channel


def _frame_writer(writer: LogWriter, town: Town, route: Route, scene: SceneOptions | None) -> Callable[[Frame], None]:
    """What writes each frame: the frame, and with `scene` the Foxglove channels beside it."""
    if scene is None:
        return writer.write
    bev = None if scene.bev_preset is None else preset(scene.bev_preset)
    channels = SceneChannels(writer, town, build_route_path(town, route.edges, route.start_offset_m), bev)

    def write(frame: Frame) -> None:
        writer.write(frame)
        channels.write(frame)

    return write


def record_route(
    town: Town, route: Route, profile: DriverProfile, path: Path, config: WorldConfig | None = None,
    scene: SceneOptions | None = None,
) -> RecordedLog:  # fmt: skip
    config = config or WorldConfig()
    metadata = drive_metadata(town, route, "autopilot", config, "recorded", profile)
    wander = LateralWander(profile, np.random.default_rng([route.seed, 1]), config.step_length_s)
    with LogWriter(path, metadata) as writer:
        result = drive_route(
            town, route, Autopilot(), config, on_frame=_frame_writer(writer, town, route, scene), profile=profile,
            frame_view=lambda f: with_lateral_offset(f, wander.step(f.ego.speed_mps)),
        )  # fmt: skip
    return RecordedLog(path, writer.frames, result, profile)


def _record_task(route: Route, profile: DriverProfile, path: Path, scene: SceneOptions | None) -> RecordedLog:
    return record_route(worker_state().town(route.town), route, profile, path, scene=scene)


def record_logs(
    routes: list[Route], out_dir: Path, seed: int, workers: int = 1, scene: SceneOptions | None = None
) -> list[RecordedLog]:
    """One log per route, `<route id>.mcap` in out_dir, in `workers` processes (libsumo allows one
    simulation per process). Profiles depend on (seed, route position) only, so the logs are the
    same whatever the number of workers."""
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [
        (route, profile_for(seed, i), out_dir / route_file_name(route.id, LOG_SUFFIX), scene)
        for i, route in enumerate(routes)
    ]
    results: list[RecordedLog] = []
    bar = tqdm(total=len(jobs), desc="recording", unit="log")
    if workers <= 1:
        for job in jobs:
            results.append(_record_task(*job))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_record_task, *job) for job in jobs]
            for future in as_completed(futures):
                results.append(future.result())
                bar.update()
    bar.close()
    order = {job[2]: i for i, job in enumerate(jobs)}
    return sorted(results, key=lambda r: order[r.path])
