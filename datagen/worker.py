"""A worker's job: drive one route in its own SUMO world, store the frames, score the drive.

Runs in a worker process (libsumo allows one simulation per process): towns, the agent and
BEV renderers are kept between the routes a process drives (`worker_state`), and torch runs on one thread, so
a route's samples are the same bytes whichever process drives it.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from datagen.job import JobSpec
from datagen.manifest import task_record, write_record
from datagen.records import RouteRecord, RouteScore, RouteStatus
from datagen.samples import encode_sample
from datagen.shards import SHARDS_DIR, RouteShardWriter
from datagen.tasks import RouteTask
from logs.errors import PribootError
from logs.frame import Frame
from metrics.results import score_outcome
from metrics.rules import rule_set
from metrics.scores import DEFAULT_IRS_LAMBDA
from priboot.bev.config import preset
from priboot.bev.render import BevDrive
from priboot.expert.features import measurements
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import active_kind
from priboot.sim.agents import Agent, agent_argument
from priboot.sim.runner import drive_route
from priboot.sim.vehicle import Command, SpeedSteer
from priboot.sim.worker_state import worker_state
from priboot.sim.world import EgoDriver, World


class RouteFailed(PribootError):
    """A route's world or drive failed; the message says why (kept picklable: one str)."""


def failure_reason(exc: Exception) -> str:
    """One line for an error: priboot's own messages as they are, others with their type."""
    return str(exc) if isinstance(exc, PribootError) else f"{type(exc).__name__}: {exc}"


class StoringAgent:
    """Drives with `agent` and stores every Nth frame the agent acts on, with what it saw and
    did. The expert's own raster is stored for its preset; `labeller` (the expert, when another
    agent drives) adds the expert's waypoints, target speed and command to each frame."""

    name: ClassVar[str] = "storing"

    def __init__(self, task: RouteTask, job: JobSpec, agent: Agent, labeller: Any | None, writer: RouteShardWriter):
        self.task, self.job, self.agent, self.labeller, self.writer = task, job, agent, labeller, writer
        self.driver: EgoDriver = agent.driver
        self.expert = agent if agent.name == "expert" else labeller
        self.drives: dict[str, BevDrive] = {}  # per stored preset, this route's
        self.path: RoutePath | None = None
        self.camera: Any | None = None
        self.scanner: Any | None = None

    def reset(self, town: Town, path: RoutePath) -> None:
        self.agent.reset(town, path)
        if self.labeller is not None:
            self.labeller.reset(town, path)
        self.path = path
        self.drives = {}
        fields = self.job.store.fields
        self.camera = worker_state().camera(town) if "camera" in fields else None
        self.scanner = worker_state().scanner(town) if "lidar" in fields else None
        if "bev" in self.job.store.fields:
            expert_bev = self.expert.policy.bev_config if self.expert is not None else None
            for name in self.job.store.bev_presets:
                # the expert's own raster is stored only where its config is the preset's (a
                # checkpoint trained on an older version of the preset keeps that version)
                if expert_bev != preset(name):
                    self.drives[name] = worker_state().renderer(town, name).start_drive(path)

    def attach_world(self, world: World) -> None:
        for agent in (self.agent, self.labeller):  # a privileged driver (the labeller) reads the world
            attach = getattr(agent, "attach_world", None)
            if attach is not None:
                attach(world)

    def act(self, frame: Frame) -> Command | None:
        command = self.agent.act(frame)
        if self.labeller is not None:
            self.labeller.act(frame)
        for drive in self.drives.values():
            drive.observe(frame)
        if frame.step % self.job.store.every_n_steps == 0:
            self._store(frame, command)
        return command

    def _store(self, frame: Frame, command: Command | None) -> None:
        assert self.path is not None
        bev: dict[str, np.ndarray] = {}
        expert, measurement = None, None
        if self.expert is not None and self.expert.last is not None:
            raster, measurement, action = self.expert.last
            expert = (action.waypoints_m, action.target_speed_mps, action.command)
            bev[self.expert.policy.bev_config.name] = raster
        if "bev" in self.job.store.fields:
            for name, drive in self.drives.items():
                bev[name] = drive.render(frame)
            bev = {name: bev[name] for name in self.job.store.bev_presets}
        if measurement is None and "measurements" in self.job.store.fields:
            measurement = measurements(frame, self.path)
        executed = command if isinstance(command, SpeedSteer) else None
        scenario = active_kind(self.task.route.scenarios, frame.route.distance_along_m)
        fields = self.job.store.fields
        camera = self.camera.render(frame) if self.camera is not None else None
        ranges = self.scanner.scan(frame) if self.scanner is not None else None
        members = encode_sample(self.task.id, frame, fields, bev, measurement, expert, executed, scenario, camera,
                                ranges)  # fmt: skip
        self.writer.add(f"{self.task.id}-{frame.step:06d}", members)


def generate_route(task: RouteTask, job: JobSpec, out_dir: str, attempt: int = 1) -> RouteRecord:
    """Drive, store and score one route; write its record; return the record. Raises
    RouteFailed (nothing of the route is left) when its world or drive fails."""
    started = time.perf_counter()
    out = Path(out_dir)
    writer = RouteShardWriter(out / SHARDS_DIR, task.id, job.store.frames_per_shard)
    try:
        state = worker_state()
        town = state.town(task.route.town)
        agent = state.agent(job.agent, agent_argument(job.agent, job.checkpoint, job.agent_config), job.agent_timeout_s)
        labelled = job.agent != "expert" and "expert" in job.store.fields
        labeller = state.agent("expert", job.checkpoint) if labelled else None
        storing = StoringAgent(task, job, agent, labeller, writer)
        result = drive_route(town, task.route, storing)
        rules = rule_set(job.rules)
        scored = score_outcome(result.outcome, rules, DEFAULT_IRS_LAMBDA, result.duration_system_s)
        kept = scored.score.driving_score >= job.min_ds
        if kept:
            shards = writer.commit()
        else:
            writer.abort()
            shards = []
    except Exception as exc:
        writer.abort()
        raise RouteFailed(f"route {task.id}: {failure_reason(exc)}") from None
    s = scored.score
    record = task_record(
        task,
        status=RouteStatus.COMPLETED if kept else RouteStatus.FILTERED,
        attempts=attempt,
        frames=writer.frames if kept else 0,
        shards=tuple(shards),
        shard_digests=tuple(writer.digests) if kept else (),
        bytes=writer.bytes if kept else 0,
        score=RouteScore(
            ds=s.driving_score, rc=s.route_completion_pct, irs=s.infraction_rate_score, km=s.km_driven,
            infractions=dict(sorted(Counter(e.kind.value for e in result.outcome.events).items())),
            end=result.end_reason, frames_driven=result.frames, duration_s=time.perf_counter() - started,
            events=tuple({**e.to_dict(), "scored": e.kind in rules.scored} for e in result.outcome.events),
        ),  # fmt: skip
        town=town.name,
    )
    write_record(out, record)
    return record
