"""What a report shows, read from any of the three things users produce: a dataset directory
(`priboot generate`), a benchmark output (`priboot benchmark --out`) or a results file
(`priboot drive`, `priboot score`). Each becomes the same list of `ReportRoute`s."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from datagen.manifest import MANIFEST, read_manifest
from datagen.records import Manifest, RouteRecord
from datagen.samples import decode_member
from datagen.shards import SHARDS_DIR, iter_shard
from logs.errors import PribootError
from logs.mcap_log import LOG_SUFFIX, LogReader
from metrics.results import read_results
from priboot.bev.config import BevConfig, preset
from priboot.bev.render import BevRenderer
from priboot.map.log_town import route_path_for_log, town_for_log
from priboot.map.town import Town
from priboot.sim.routes import Route, route_from_dict

# Clips of a route's drive: for each (start_s, end_s) window asked, its (time_s, (C, H, W) raster)
# pairs; and the preset. All windows in one call: the log or shards are read once.
Clip = list[tuple[float, np.ndarray]]
ClipSource = Callable[[Sequence[tuple[float, float]]], tuple[list[Clip], BevConfig]]


def _windows_of(time_s: float, windows: Sequence[tuple[float, float]]) -> list[int]:
    return [k for k, (start_s, end_s) in enumerate(windows) if start_s <= time_s < end_s]


@dataclass
class ReportRoute:
    id: str
    group: str  # what it was driven in: the dataset, a benchmark condition and agent, a results file
    town: str  # the town's short name
    density: str
    ds: float | None  # None: not driven (pending or failed)
    rc: float | None
    irs: float | None
    km: float
    status: str
    events: list[dict[str, Any]]  # Infraction.to_dict with "scored"
    town_source: str | None = None  # what Town.load takes, where known
    edges: tuple[str, ...] = ()
    start_offset_m: float = 0.0
    clip: ClipSource | None = None
    error: str = ""


@dataclass
class ReportData:
    kind: str  # "dataset", "benchmark" or "results"
    source: Path
    routes: list[ReportRoute]
    provenance_title: str  # "the job", "the suite", ...
    provenance: str  # its text (job.toml, the suite's conditions)
    tables: list[tuple[str, list[str], list[list[object]]]] = field(default_factory=list)  # title, headers, rows


# ---- clips -------------------------------------------------------------------------------
def log_clip(log: Path, towns: dict[str, Town], config: BevConfig) -> ClipSource:
    """A clip from a log: its frames rendered in order (history and stops need the drive up to
    the window), the window's kept."""

    def clip(windows: Sequence[tuple[float, float]]) -> tuple[list[Clip], BevConfig]:
        clips: list[Clip] = [[] for _ in windows]
        with LogReader(log) as reader:
            town = town_for_log(reader.metadata, log, towns)
            drive = BevRenderer(town, config).start_drive(route_path_for_log(town, reader.metadata, log))
            for frame in reader.frames(end_time_s=max((end for _, end in windows), default=0.0)):
                drive.observe(frame)
                inside = _windows_of(frame.time_s, windows)
                if inside:
                    raster = drive.render(frame)
                    for k in inside:
                        clips[k].append((frame.time_s, raster))
        return clips, config

    return clip


def _stored_samples(root: Path, record: RouteRecord) -> Iterator[dict[str, bytes]]:
    for shard in record.shards:
        for _, members in iter_shard(root / SHARDS_DIR / shard):
            yield members


def dataset_clip(root: Path, record: RouteRecord, preset_name: str) -> ClipSource:
    """A clip from a dataset's stored BEV of `preset_name` (the very rasters it stores)."""
    member = f"bev_{preset_name}.npy.zst"
    config = preset(preset_name)

    def clip(windows: Sequence[tuple[float, float]]) -> tuple[list[Clip], BevConfig]:
        clips: list[Clip] = [[] for _ in windows]
        for members in _stored_samples(root, record):
            time_s = float(decode_member("meta.json", members["meta.json"])["time_s"])
            inside = _windows_of(time_s, windows)
            if inside and member in members:
                raster = decode_member(member, members[member])
                for k in inside:
                    clips[k].append((time_s, raster))
        return clips, config

    return clip


# ---- sources -----------------------------------------------------------------------------
def _dataset(root: Path) -> ReportData:
    from datagen.report import HEADERS, dataset_rows

    manifest: Manifest = read_manifest(root)
    bev = manifest.bev_presets[0] if manifest.bev_presets else None
    routes = []
    for r in manifest.routes:
        s = r.score
        routes.append(ReportRoute(
            id=r.id, group="dataset", town=r.town or r.route.town, density=r.density,
            ds=None if s is None else s.ds, rc=None if s is None else s.rc, irs=None if s is None else s.irs,
            km=0.0 if s is None else s.km, status=r.status.value, events=[] if s is None else list(s.events),
            town_source=r.route.town, edges=r.route.edges, start_offset_m=r.route.start_offset_m,
            clip=dataset_clip(root, r, bev) if bev and r.frames else None, error=r.error,
        ))  # fmt: skip
    job = root / "job.toml"
    provenance = job.read_text() if job.is_file() else "(no job.toml in the dataset directory)"
    tables = [("routes by town and density", list(HEADERS), dataset_rows(manifest))]
    return ReportData("dataset", root, routes, "the job (job.toml)", provenance, tables)


def _record_route_id(record: dict[str, Any]) -> str:
    return record.get("priboot_route_id") or record["route_id"]


def _results_routes(document: dict[str, Any], group: str, logs: dict[str, Path], towns: dict[str, Town],
                    planned: dict[str, Route]) -> list[ReportRoute]:  # fmt: skip
    """The routes of a results document; `logs` by file name (what a record's save_name says),
    `planned` by route id: where known, the route's town and edges (for the map)."""
    routes = []
    for r in document["_checkpoint"]["records"]:
        scores = r["scores"]
        route_id = _record_route_id(r)
        route = ReportRoute(
            id=route_id, group=group, town=r.get("town_name", ""), density="", ds=scores["score_composed"],
            rc=scores["score_route"], irs=r.get("irs"), km=r.get("km_driven", 0.0), status=r["status"],
            events=list(r.get("events", [])),
        )  # fmt: skip
        known = planned.get(route_id)
        if known is not None:
            route.density, route.town_source = known.density, known.town
            route.edges, route.start_offset_m = known.edges, known.start_offset_m
        log = logs.get(r.get("save_name") or "")
        if log is not None:
            route.clip = log_clip(log, towns, preset("default"))
        routes.append(route)
    return routes


def _benchmark(root: Path, towns: dict[str, Town]) -> ReportData:
    from priboot.benchmark.run import SUITE_FILE
    from priboot.benchmark.suite import load_suite

    summaries = [root / "summary.json"] if (root / "summary.json").is_file() else sorted(root.glob("*/summary.json"))
    first = json.loads(summaries[0].read_text())
    # the suite the run drove, saved beside its results (outputs written before: the shipped suite by name)
    suite = load_suite(str(root / SUITE_FILE) if (root / SUITE_FILE).is_file() else first["suite"])
    planned = {route.id: route for c in suite.conditions for route in c.routes}
    routes: list[ReportRoute] = []
    by_condition: dict[str, list[list[object]]] = {c.name: [] for c in suite.conditions}
    autopilot: dict[str, list[object]] = {}
    for summary_path in summaries:
        agent_dir = summary_path.parent
        summary = json.loads(summary_path.read_text())
        for condition, figures in summary["conditions"].items():
            document = read_results(agent_dir / f"{condition}.json")
            logs = {log.name: log for log in (agent_dir / "logs").glob(f"*{LOG_SUFFIX}")}
            routes += _results_routes(document, f"{condition} / {summary['agent']}", logs, towns, planned)
            by_condition.setdefault(condition, []).append(
                [condition, summary["agent"], figures["routes"], figures["ds"], figures["rc"], figures["irs"],
                 figures["km"], _per_km(figures["per_km"])])  # fmt: skip
            auto = (summary.get("autopilot_conditions") or {}).get(condition)
            if auto:  # the same reference in every agent's summary: one row, after the agents
                autopilot[condition] = [condition, "autopilot", auto["routes"], auto["ds"], auto["rc"], auto["irs"],
                                        auto["km"], _per_km(auto["per_km"])]  # fmt: skip
    rows: list[list[object]] = []
    for condition, agent_rows in by_condition.items():
        rows += agent_rows + ([autopilot[condition]] if condition in autopilot else [])
    provenance = "\n".join(
        [f"suite {suite.name} v{suite.suite_version}: {suite.what}",
         f"rules {first['rules']}, checkpoint {first.get('checkpoint', '')}"]
        + [f"  {c.name}: {len(c.routes)} routes, {c.what}" for c in suite.conditions]
    )
    headers = ["condition", "driver", "routes", "DS", "RC", "IRS", "km", "infractions per km"]
    tables = [("DS, RC and IRS by condition", headers, rows)]
    return ReportData("benchmark", root, routes, "the suite", provenance, tables)


def _per_km(per_km: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in per_km.items()) or "-"


def _logs_near(path: Path, names: set[str]) -> dict[str, Path]:
    """The logs a results file names, found beside it or below its directory."""
    found: dict[str, Path] = {}
    for log in sorted(path.parent.rglob("*.mcap")):
        if log.name in names and log.name not in found:
            found[log.name] = log
    return found


def _results(path: Path, towns: dict[str, Town]) -> ReportData:
    document = read_results(path)
    records = document["_checkpoint"]["records"]
    logs = _logs_near(path, {r["save_name"] for r in records if r.get("save_name")})
    planned: dict[str, Route] = {}
    for r in records:  # a results file names its logs: each log holds its route
        log = logs.get(r.get("save_name") or "")
        if log is not None:
            with LogReader(log) as reader:
                planned[_record_route_id(r)] = route_from_dict(reader.metadata.route)
    routes = _results_routes(document, path.name, logs, towns, planned)
    priboot = document.get("priboot", {})
    provenance = json.dumps(priboot, indent=1) if priboot else "(the results file says nothing of how it was made)"
    return ReportData("results", path, routes, "the run (results file)", provenance)


def load_report_data(source: Path, towns: dict[str, Town] | None = None) -> ReportData:
    """A dataset directory, a benchmark output directory or a results .json file."""
    towns = towns if towns is not None else {}
    if source.is_dir() and (source / MANIFEST).is_file():
        return _dataset(source)
    if source.is_dir() and ((source / "summary.json").is_file() or any(source.glob("*/summary.json"))):
        return _benchmark(source, towns)
    if source.is_file() and source.suffix == ".json":
        return _results(source, towns)
    if not source.exists():
        raise PribootError(f"{source} does not exist")
    raise PribootError(
        f"{source}: not a dataset directory (no {MANIFEST}), a benchmark output (no */summary.json) or a results .json"
    )
