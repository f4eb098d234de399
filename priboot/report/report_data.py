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

from datagen.dataset import dataset_schema
from datagen.manifest import MANIFEST, read_manifest
from datagen.records import Manifest, RouteRecord
from datagen.samples import BEV_PREFIX, decode_sample
from datagen.schema import SampleSchema
from datagen.shards import SHARDS_DIR, iter_shard, shard_size_problem
from logs.errors import PribootError
from logs.json_file import read_json
from logs.mcap_log import LOG_SUFFIX, LogReader
from logs.outputs import check_file_name
from metrics.events import InfractionKind
from metrics.results import read_results
from priboot.benchmark.suite import check_autopilot_figures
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


def dataset_clip(root: Path, record: RouteRecord, preset_name: str, schema: SampleSchema) -> ClipSource:
    """A clip from a dataset's stored BEV of `preset_name` (the very rasters it stores; each
    checked against the dataset's `schema` before it is decompressed)."""
    field = BEV_PREFIX + preset_name
    config = preset(preset_name)

    def clip(windows: Sequence[tuple[float, float]]) -> tuple[list[Clip], BevConfig]:
        clips: list[Clip] = [[] for _ in windows]
        for members in _stored_samples(root, record):
            sample = decode_sample(members, {field}, schema)
            time_s = float(sample["meta"]["time_s"])
            inside = _windows_of(time_s, windows)
            if inside and field in sample:
                raster = sample[field]
                for k in inside:
                    clips[k].append((time_s, raster))
        return clips, config

    return clip


# ---- sources -----------------------------------------------------------------------------
def _dataset(root: Path) -> ReportData:
    from datagen.report import HEADERS, dataset_rows

    manifest: Manifest = read_manifest(root)
    for record in manifest.kept:  # a report never meets a missing or cut shard half-way through its clips
        sizes = {d.name: d.bytes for d in record.shard_digests or ()}
        for name in record.shards:
            problem = shard_size_problem(root / SHARDS_DIR / name, sizes.get(name))
            if problem:
                raise PribootError(f"{root}: route {record.id}: {problem}; run priboot dataset verify {root}")
    bev = manifest.bev_presets[0] if manifest.bev_presets else None
    schema = dataset_schema(root, manifest)
    routes = []
    for r in manifest.routes:
        s = r.score
        routes.append(ReportRoute(
            id=r.id, group="dataset", town=r.town or r.route.town, density=r.density,
            ds=None if s is None else s.ds, rc=None if s is None else s.rc, irs=None if s is None else s.irs,
            km=0.0 if s is None else s.km, status=r.status.value, events=[] if s is None else list(s.events),
            town_source=r.route.town, edges=r.route.edges, start_offset_m=r.route.start_offset_m,
            clip=dataset_clip(root, r, bev, schema) if bev and r.frames else None, error=r.error,
        ))  # fmt: skip
    job = root / "job.toml"
    provenance = job.read_text() if job.is_file() else "(no job.toml in the dataset directory)"
    tables = [("routes by town and density", list(HEADERS), dataset_rows(manifest))]
    return ReportData("dataset", root, routes, "the job (job.toml)", provenance, tables)


def _record_route_id(record: dict[str, Any]) -> str:
    return record.get("priboot_route_id") or record["route_id"]


def _checked_records(document: dict[str, Any], where: str) -> list[dict[str, Any]]:
    """The results document's records, each checked for what a report shows: one line naming the
    file, the record and the value otherwise (a NaN or 1e308 score is refused, not shown)."""
    records = document["_checkpoint"]["records"]
    for i, record in enumerate(records):
        at = f"{where}: record #{i}"
        if not isinstance(record, dict):
            raise PribootError(f"{at} is not an object, got {record!r:.60}")
        scores = record.get("scores")
        if not isinstance(scores, dict):
            raise PribootError(f"{at} has no scores")
        for key in ("score_composed", "score_route"):
            _check_number(scores.get(key), f"{at}: scores.{key}", 0.0, 100.0)
        if record.get("irs") is not None:
            _check_number(record["irs"], f"{at}: irs", 0.0, 100.0)
        _check_number(record.get("km_driven", 0.0), f"{at}: km_driven", 0.0, 1e6)
        route_id = record.get("priboot_route_id") or record.get("route_id")
        for key, value in (("route id", route_id), ("status", record.get("status"))):
            if not isinstance(value, str):
                raise PribootError(f"{at}: its {key} must be a string, got {value!r:.60}")
        for key in ("town_name", "save_name"):
            if not isinstance(record.get(key, ""), str):
                raise PribootError(f"{at}: {key} must be a string, got {record[key]!r:.60}")
        events = record.get("events", [])
        if not isinstance(events, list):
            raise PribootError(f"{at}: events must be a list")
        for j, event in enumerate(events):
            _check_event(event, f"{at}: event #{j}")
    return records


_KINDS = {kind.value for kind in InfractionKind}


def _check_event(event: object, at: str) -> None:
    if not isinstance(event, dict):
        raise PribootError(f"{at} is not an object")
    if event.get("kind") not in _KINDS:
        raise PribootError(f"{at}: unknown event kind {event.get('kind')!r:.60}; known: {', '.join(sorted(_KINDS))}")
    _check_number(event.get("time_s"), f"{at}: time_s", 0.0, 1e9)
    for key in ("x_m", "y_m"):
        if event.get(key) is not None:
            _check_number(event[key], f"{at}: {key}", -1e9, 1e9)
    if not isinstance(event.get("description"), str) or not isinstance(event.get("scored", True), bool):
        raise PribootError(f"{at}: description must be a string and scored true or false")


def _check_number(value: object, at: str, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
        raise PribootError(f"{at} must be a number within {low:g}-{high:g}, got {value!r:.60}")


def _results_routes(records: list[dict[str, Any]], group: str, logs: dict[str, Path], towns: dict[str, Town],
                    planned: dict[str, Route]) -> list[ReportRoute]:  # fmt: skip
    """The routes of a results document's records (`_checked_records`); `logs` by file name (what
    a record's save_name says), `planned` by route id: where known, the route's town and edges."""
    routes = []
    for r in records:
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
    first = _summary(summaries[0])
    # the suite the run drove, saved beside its results (outputs written before: the shipped suite by name)
    suite = load_suite(str(root / SUITE_FILE) if (root / SUITE_FILE).is_file() else first["suite"])
    planned = {route.id: route for c in suite.conditions for route in c.routes}
    routes: list[ReportRoute] = []
    by_condition: dict[str, list[list[object]]] = {c.name: [] for c in suite.conditions}
    autopilot: dict[str, list[object]] = {}
    for summary_path in summaries:
        agent_dir = summary_path.parent
        summary = _summary(summary_path)
        agent = str(summary["agent"])
        for condition, figures in summary["conditions"].items():
            check_file_name(condition, f"{summary_path}: condition name")  # it names a file beside the summary
            check_autopilot_figures(figures, None, f"{summary_path}: condition {condition!r}")
            results = agent_dir / f"{condition}.json"
            records = _checked_records(read_results(results), str(results))
            # the condition's own logs (conditions share route ids), else an older run's flat ones
            kept = agent_dir / "logs"
            logs = {log.name: log for log in [*kept.glob(f"*{LOG_SUFFIX}"), *(kept / condition).glob(f"*{LOG_SUFFIX}")]}
            routes += _results_routes(records, f"{condition} / {agent}", logs, towns, planned)
            by_condition.setdefault(condition, []).append(
                [condition, agent, figures["routes"], figures["ds"], figures["rc"], figures["irs"],
                 figures["km"], _per_km(figures["per_km"])])  # fmt: skip
            auto = (summary.get("autopilot_conditions") or {}).get(condition)
            if auto:  # the same reference in every agent's summary: one row, after the agents
                check_autopilot_figures(auto, None, f"{summary_path}: the autopilot's condition {condition!r}")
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


def _summary(path: Path) -> dict[str, Any]:
    summary = read_json(path, "benchmark summary")
    if not isinstance(summary, dict) or not isinstance(summary.get("conditions"), dict) \
            or not isinstance(summary.get("agent"), str) or not isinstance(summary.get("rules", ""), str):
        raise PribootError(f"benchmark summary {path} is not one (an object with agent, rules and conditions)")
    return summary


def _per_km(per_km: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in per_km.items()) or "-"


def _logs_near(path: Path, names: set[str]) -> dict[str, Path]:
    """The logs a results file names: a benchmark's for its condition first
    (`logs/<condition>/`, conditions share route ids), else beside it or below its directory."""
    found: dict[str, Path] = {}
    own = path.parent / "logs" / path.stem
    for log in [*sorted(own.glob("*.mcap")), *sorted(path.parent.rglob("*.mcap"))]:
        if log.name in names and log.name not in found:
            found[log.name] = log
    return found


def _results(path: Path, towns: dict[str, Town]) -> ReportData:
    document = read_results(path)
    records = _checked_records(document, str(path))
    logs = _logs_near(path, {r["save_name"] for r in records if r.get("save_name")})
    planned: dict[str, Route] = {}
    for r in records:  # a results file names its logs: each log holds its route
        log = logs.get(r.get("save_name") or "")
        if log is not None:
            with LogReader(log) as reader:
                planned[_record_route_id(r)] = route_from_dict(reader.metadata.route)
    routes = _results_routes(records, path.name, logs, towns, planned)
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
