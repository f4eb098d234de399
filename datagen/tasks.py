"""The job's routes as tasks: one route, one SUMO world, one id that names its shards."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, replace
from pathlib import Path

from datagen.job import JobSpec
from logs.errors import PribootError
from priboot.map.route_path import build_route_path
from priboot.map.town import Town, cached_town
from priboot.sim.routes import Route, load_routes, route_to_dict, sample_routes, validate_route
from priboot.towns import absolute_town
from priboot.towns.generated import expand_town_names

_UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")


@dataclass(frozen=True)
class RouteTask:
    """`id` is unique in the job and safe in file names and WebDataset keys (no dots)."""

    index: int
    id: str
    route: Route
    source: str  # "sampled" or the route file
    length_m: float

    def to_dict(self) -> dict:
        return {"index": self.index, "id": self.id, "route": route_to_dict(self.route), "source": self.source,
                "length_m": self.length_m}  # fmt: skip


MAX_TASK_ID_BYTES = 64  # shard members are named <id>-<step>.<field>, in tar's 100 bytes


def safe_id(text: str) -> str:
    """A task id from a route id: letters, digits, _ and - only; a long one is cut and given a
    hash of the whole, so ids stay unique and fit the shards' member names."""
    cleaned = _UNSAFE.sub("_", text).strip("_") or "route"
    if len(cleaned) <= MAX_TASK_ID_BYTES:
        return cleaned
    return f"{cleaned[: MAX_TASK_ID_BYTES - 9]}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def plan_tasks(job: JobSpec, towns: dict[str, Town] | None = None) -> list[RouteTask]:
    """Every route of the job in a fixed order: sampled ones by town, density and seed, then the
    route files' own. The same job always gives the same tasks."""
    towns = towns if towns is not None else {}

    def town(source: str) -> Town:
        return cached_town(towns, source)

    planned: list[tuple[str, Route, str]] = []
    r = job.routes
    if r.count:
        for source in expand_town_names(r.towns):
            t = town(source)
            for density in r.densities:
                for seed in r.seeds:
                    for i, route in enumerate(sample_routes(t, r.count, r.min_length_m, seed, density)):
                        planned.append((f"{t.name}-{density}-s{seed}-{i:03d}", route, "sampled"))
    for file in r.files:
        for route in load_routes(Path(file)):
            route = replace(route, town=absolute_town(route.town))  # workers may run elsewhere (Ray)
            validate_route(town(route.town), route)
            planned.append((route.id, route, file))
    tasks, seen = [], set()
    for index, (name, route, source) in enumerate(planned):
        task_id = safe_id(name)
        if task_id in seen:
            raise PribootError(f"route id {name!r} ({source}) appears twice in the job")
        seen.add(task_id)
        length_m = build_route_path(town(route.town), route.edges, route.start_offset_m).length_m
        tasks.append(RouteTask(index, task_id, replace(route, id=task_id), source, round(length_m, 2)))
    return tasks
