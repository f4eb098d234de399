"""The generation job: what to drive, how to store it, and where; read from TOML and validated.

Every key is optional (the defaults are the built-in job that `priboot generate` runs with no
file); an unknown key or a value of the wrong kind is an error that names the file and the key.
Relative paths (route files, network towns, the checkpoint, the output) are relative to the
directory `priboot generate` runs in.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from logs.atomic import file_sha256
from logs.errors import PribootError
from priboot.route_defaults import DEFAULT_DENSITY, DEFAULT_MIN_ROUTE_LENGTH_M, DEFAULT_SAMPLING_SEED
from priboot.scenarios import KINDS
from priboot.sim.agent_file import agent_files, is_agent_spec, resolve_agent_spec
from priboot.sim.agent_guard import DEFAULT_AGENT_TIMEOUT_S
from priboot.towns import absolute_town

FIELDS = ("bev", "measurements", "expert", "boxes", "signals", "frame", "camera", "lidar")
DEFAULT_FIELDS = ("bev", "measurements", "expert", "boxes", "signals")


def _doc(default: Any, text: str) -> Any:
    """A job key with its documentation: the printed job (`job_toml`) comments each key with it."""
    return field(default=default, metadata={"doc": text})


def _docs(spec: type, prefix: str = "") -> dict[str, str]:
    return {prefix + f.name: f.metadata["doc"] for f in fields(spec) if "doc" in f.metadata}


@dataclass(frozen=True)
class RouteSpec:
    towns: tuple[str, ...] = _doc(
        ("grid",),
        "towns: built-in names (priboot towns list), sumo:<name>, gen:<family>:<seed> or a range "
        "gen:<family>:<a>-<b>, or .net.xml paths",
    )
    densities: tuple[str, ...] = _doc((DEFAULT_DENSITY,), "background traffic: empty, regular, dense")
    seeds: tuple[int, ...] = _doc((DEFAULT_SAMPLING_SEED,), "each seed samples its own routes and traffic")
    count: int = _doc(4, "routes sampled per town, density and seed")
    min_length_m: float = _doc(DEFAULT_MIN_ROUTE_LENGTH_M, "length of sampled routes")
    files: tuple[str, ...] = _doc(
        (), "route-set JSON files (priboot routes sample), driven as they are, besides the sampled ones"
    )
    scenarios: tuple[str, ...] = _doc(
        (), "scenario kinds (priboot scenarios list) placed on every sampled route with room for them"
    )


@dataclass(frozen=True)
class StoreSpec:
    fields: tuple[str, ...] = _doc(
        DEFAULT_FIELDS,
        "per stored frame: bev, measurements, expert (waypoints, target speed, command), "
        "boxes (every actor, ego frame), signals, frame (the full Frame), camera (the front semantic camera's "
        "labels and depth, PNG), lidar (the range scan)",
    )
    bev_presets: tuple[str, ...] = _doc(("default",), "BEV presets stored with the bev field (priboot bev presets)")
    every_n_steps: int = _doc(1, "store every Nth simulation step (10 Hz / N)")
    frames_per_shard: int = _doc(1000, "frames per shard file at most")


@dataclass(frozen=True)
class JobSpec:
    out: str = _doc(
        "priboot-dataset", "output directory; rerunning the job into it resumes (completed routes are skipped)"
    )
    agent: str = _doc(
        "expert",
        "who drives: expert (the BEV expert), autopilot (SUMO's driver), labeller (the privileged teacher), "
        "blind or idle; or your own: path/to/agent.py:Name or package.module:Name",
    )
    agent_config: str = _doc("", "a file handed to your own agent's setup(config_path); \"\" is none")
    agent_timeout_s: float = _doc(
        DEFAULT_AGENT_TIMEOUT_S, "your own agent's wall-clock limit a call (load, reset, act): past it the route fails",
    )
    checkpoint: str = _doc("", 'the expert\'s checkpoint (.pt); "" is the shipped one')
    workers: int = _doc(2, "worker processes, one SUMO world each (with --backend ray: routes in flight)")
    retries: int = _doc(2, "extra tries for a route whose world fails, before it is marked failed")
    min_ds: float = _doc(0.0, "keep only routes whose Driving Score is at least this (0 keeps every route)")
    rules: str = _doc("lb2", "scoring rule set: lb2, lb1, lb21 or bench2drive")
    routes: RouteSpec = field(default_factory=RouteSpec)
    store: StoreSpec = field(default_factory=StoreSpec)

    def __post_init__(self) -> None:
        validate_job(self, "job")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_absolute_paths(self) -> JobSpec:
        """The same job with every path absolute: workers (Ray's above all) need not share the
        directory the job was started in."""
        def absolute(path: str) -> str:
            return str(Path(path).resolve()) if path else path

        towns = tuple(absolute_town(t) for t in self.routes.towns)
        routes = replace(self.routes, towns=towns, files=tuple(absolute(f) for f in self.routes.files))
        agent = resolve_agent_spec(self.agent) if is_agent_spec(self.agent) else self.agent
        return replace(self, out=absolute(self.out), checkpoint=absolute(self.checkpoint), routes=routes,
                       agent=agent, agent_config=absolute(self.agent_config))  # fmt: skip

    def fingerprint(self) -> str:
        """What makes two jobs write the same dataset: everything but where and how fast (out,
        workers, retries, the agent's time limit), plus the checkpoint's bytes (a retrained expert is another job)."""
        data = self.to_dict()
        for key in ("out", "workers", "retries", "agent_timeout_s"):
            data.pop(key)
        if not data["routes"].get("scenarios"):
            data["routes"].pop("scenarios", None)  # a job from before scenarios keeps its fingerprint (it resumes)
        data["checkpoint_sha256"] = _checkpoint_digest(self)
        if not data["agent_config"]:
            data.pop("agent_config")  # a job from before user agents keeps its fingerprint
        if is_agent_spec(self.agent):  # an agent's file edited in place is another job
            data["agent_sha256"] = [file_sha256(p) for p in agent_files(self.agent, self.agent_config or None)]
        # the files' content, not just their names: a route file or network edited in place is another job
        files = (*self.routes.files, *(t for t in self.routes.towns if t.endswith((".net.xml", ".net.xml.gz"))))
        data["file_sha256"] = {path: file_sha256(Path(path)) for path in files if Path(path).is_file()}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def _checkpoint_digest(job: JobSpec) -> str:
    if job.agent != "expert" and "expert" not in job.store.fields:
        return ""
    from priboot.expert.checkpoint import checkpoint_sha256

    return checkpoint_sha256(job.checkpoint or None)


def _fail(where: str, key: str, message: str) -> PribootError:
    return PribootError(f"{where}: {key} {message}")


def validate_job(job: JobSpec, where: str) -> None:
    """Check every value; `where` names the file in the error."""
    from metrics.rules import RULE_SETS
    from priboot.bev.config import PRESETS
    from priboot.sim.agents import AGENT_NAMES
    from priboot.sim.routes import MAX_SEED
    from priboot.sim.traffic import DENSITIES
    from priboot.towns import check_town
    from priboot.towns.generated import expand_town_names

    if is_agent_spec(job.agent):
        try:
            resolve_agent_spec(job.agent)  # the file exists (it is loaded, and checked, before any route)
        except PribootError as exc:
            raise PribootError(f"{where}: {exc}") from None
    elif job.agent not in AGENT_NAMES:
        raise _fail(where, "agent", f"must be one of {', '.join(AGENT_NAMES)} or path/to/agent.py:Name, "
                                    f"got {job.agent!r}")  # fmt: skip
    if job.agent_config and not is_agent_spec(job.agent):
        raise _fail(where, "agent_config", f"is for your own agent (path/to/agent.py:Name), not {job.agent!r}")
    if job.agent_config and not Path(job.agent_config).is_file():
        raise _fail(where, "agent_config", f"names no file: {job.agent_config}")
    if job.checkpoint and not Path(job.checkpoint).is_file():
        raise _fail(where, "checkpoint", f"names no file: {job.checkpoint}")
    if job.workers < 1:
        raise _fail(where, "workers", f"must be >= 1, got {job.workers}")
    if not 0 < job.agent_timeout_s < float("inf"):
        raise _fail(where, "agent_timeout_s", f"must be a number of seconds > 0, got {job.agent_timeout_s}")
    if job.retries < 0:
        raise _fail(where, "retries", f"must be >= 0, got {job.retries}")
    if not 0.0 <= job.min_ds <= 100.0:
        raise _fail(where, "min_ds", f"must be within 0-100, got {job.min_ds}")
    if job.rules not in RULE_SETS:
        raise _fail(where, "rules", f"must be one of {', '.join(RULE_SETS)}, got {job.rules!r}")
    if not job.out:
        raise _fail(where, "out", "must name a directory")
    r = job.routes
    try:
        towns = expand_town_names(r.towns)
    except PribootError as exc:
        raise _fail(where, "routes.towns", str(exc)) from None
    for town in towns:
        try:
            check_town(town)
        except PribootError as exc:
            raise _fail(where, "routes.towns", f"has a bad town {town!r}: {exc}") from None
    for density in r.densities:
        if density not in DENSITIES:
            raise _fail(where, "routes.densities", f"has unknown density {density!r}; known: {', '.join(DENSITIES)}")
    for seed in r.seeds:
        if not 0 <= seed <= MAX_SEED:
            raise _fail(where, "routes.seeds", f"must be within 0-{MAX_SEED}, got {seed}")
    if r.count < 0:
        raise _fail(where, "routes.count", f"must be >= 0, got {r.count}")
    if r.min_length_m <= 0:
        raise _fail(where, "routes.min_length_m", f"must be positive, got {r.min_length_m}")
    for kind in r.scenarios:
        if kind not in KINDS:
            raise _fail(
                where, "routes.scenarios", f"has unknown scenario kind {kind!r}; known: {', '.join(sorted(KINDS))}"
            )
    for path in r.files:
        if not Path(path).is_file():
            raise _fail(where, "routes.files", f"names no file: {path}")
    if not r.files and (r.count == 0 or not r.towns or not r.densities or not r.seeds):
        raise _fail(where, "routes", "samples no route: give towns, densities, seeds and count >= 1, or files")
    s = job.store
    for name in s.fields:
        if name not in FIELDS:
            raise _fail(where, "store.fields", f"has unknown field {name!r}; known: {', '.join(FIELDS)}")
    if not s.fields:
        raise _fail(where, "store.fields", "is empty: nothing would be stored")
    for name in s.bev_presets:
        if name not in PRESETS:
            raise _fail(where, "store.bev_presets", f"has unknown preset {name!r}; known: {', '.join(PRESETS)}")
    if "bev" in s.fields and not s.bev_presets:
        raise _fail(where, "store.bev_presets", "is empty but store.fields has 'bev'")
    if s.every_n_steps < 1:
        raise _fail(where, "store.every_n_steps", f"must be >= 1, got {s.every_n_steps}")
    if s.frames_per_shard < 1:
        raise _fail(where, "store.frames_per_shard", f"must be >= 1, got {s.frames_per_shard}")


# ---- TOML -------------------------------------------------------------------------------
_SECTIONS = {"routes": RouteSpec, "store": StoreSpec}


def _coerce(where: str, key: str, value: Any, default: Any) -> Any:
    """A TOML value as the type of the field's default, or an error naming the key."""
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise _fail(where, key, f"must be a list, got {value!r}")
        kind = type(default[0]) if default else str
        if key == "routes.seeds":
            kind = int
        return tuple(_coerce(where, key, v, kind()) for v in value)
    if isinstance(default, bool) or isinstance(value, bool):
        if type(value) is not type(default):
            raise _fail(where, key, f"must be {type(default).__name__}, got {value!r}")
        return value
    if isinstance(default, float) and isinstance(value, int):
        return float(value)
    if not isinstance(value, type(default)):
        raise _fail(where, key, f"must be {type(default).__name__}, got {value!r}")
    return value


def _section(where: str, cls: type, table: Any, prefix: str) -> Any:
    if not isinstance(table, dict):
        raise _fail(where, prefix.rstrip("."), "must be a table")
    defaults = cls()
    known = {f.name for f in fields(cls)}
    values = {}
    for key, value in table.items():
        if key not in known:
            raise _fail(where, f"{prefix}{key}", f"is not a job key; known: {', '.join(sorted(known))}")
        if key in _SECTIONS and not prefix:
            values[key] = _section(where, _SECTIONS[key], value, f"{key}.")
        else:
            values[key] = _coerce(where, f"{prefix}{key}", value, getattr(defaults, key))
    return values


def job_from_dict(data: dict[str, Any], where: str = "job") -> JobSpec:
    values = _section(where, JobSpec, data, "")
    for key, cls in _SECTIONS.items():
        if key in values:
            values[key] = cls(**values[key])
    try:
        return JobSpec(**values)
    except PribootError as exc:  # validated as "job": name the file instead
        raise PribootError(f"{where}{str(exc).removeprefix('job')}") from None


def load_job(path: Path) -> JobSpec:
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise PribootError(f"job file {path}: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PribootError(f"job file {path}: not valid TOML ({exc})") from None
    return job_from_dict(data, f"job file {path}")


def _toml_value(value: Any) -> str:
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def job_toml(job: JobSpec, title: str = "a priboot generate job") -> str:
    """The job as documented TOML that `load_job` reads back to the same job."""
    lines = [f"# {title}", "# every key is optional: a missing one takes its built-in default", ""]
    data = job.to_dict()
    docs = {**_docs(JobSpec), **_docs(RouteSpec, "routes."), **_docs(StoreSpec, "store.")}

    def emit(prefix: str, table: dict[str, Any]) -> None:
        for key, value in table.items():
            if not isinstance(value, dict):
                lines.extend([f"# {docs[prefix + key]}", f"{key} = {_toml_value(value)}"])

    emit("", data)
    for section in _SECTIONS:
        lines += ["", f"[{section}]"]
        emit(f"{section}.", data[section])
    return "\n".join(lines) + "\n"
