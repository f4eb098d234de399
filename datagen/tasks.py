"""The job's routes as tasks: one route, one SUMO world, one id that names its shards."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from datagen.job import JobSpec
from logs.errors import PribootError
from logs.outputs import check_file_name
from priboot.map.route_path import build_route_path
from priboot.map.town import Town, cached_town
from priboot.scenarios.placement import place_scenarios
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

    def __post_init__(self) -> None:
        check_file_name(self.id, "route id")  # it names the route's record and shards: never a path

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


def plan_tasks(job: JobSpec, towns: dict[str, Town] | None = None, progress: bool = False) -> list[RouteTask]:
    """Every route of the job in a fixed order: sampled ones by town, density and seed, then the
    route files' own. The same job always gives the same tasks. A progress bar (`progress`)
    counts the towns, which are built here on first use (a job over thousands of generated
    towns spends minutes on them before any route is driven); sampled towns are not kept."""
    towns = towns if towns is not None else {}

    def length_m(town: Town, route: Route) -> float:
        return round(build_route_path(town, route.edges, route.start_offset_m).length_m, 2)

    planned: list[tuple[str, Route, str, float]] = []
    r = job.routes
    if r.count:
        names = list(expand_town_names(r.towns))
        for source in tqdm(names, desc="towns", unit="town", disable=not progress or len(names) < 2):
            t = Town.load(source) if source not in towns else towns[source]
            for density in r.densities:
                for seed in r.seeds:
                    sampled = sample_routes(t, r.count, r.min_length_m, seed, density)
                    if r.scenarios:
                        sampled = place_scenarios(t, sampled, list(r.scenarios), seed, require_every_kind=False)
                    for i, route in enumerate(sampled):
                        planned.append((f"{t.name}-{density}-s{seed}-{i:03d}", route, "sampled", length_m(t, route)))
    for file in r.files:
        for route in load_routes(Path(file)):
            route = replace(route, town=absolute_town(route.town))  # workers may run elsewhere (Ray)
            t = cached_town(towns, route.town)
            validate_route(t, route)
            planned.append((route.id, route, file, length_m(t, route)))
    tasks, seen = [], set()
    for index, (name, route, source, length) in enumerate(planned):
        task_id = safe_id(name)
        if task_id in seen:
            raise PribootError(f"route id {name!r} ({source}) appears twice in the job")
        seen.add(task_id)
        tasks.append(RouteTask(index, task_id, replace(route, id=task_id), source, length))
    return tasks
