"""A dataset's records as types: one `RouteRecord` per route, and the `Manifest` that lists them.

On disk both are JSON (`routes/<id>.json`, `manifest.json`); in code they are frozen dataclasses,
read with a one-line error that names the file and key when one is damaged.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

from datagen.schema import SampleSchema
from datagen.shards import SHARD_SUFFIX, ShardDigest
from datagen.tasks import RouteTask
from logs.errors import PribootError
from logs.outputs import check_file_name
from priboot.sim.routes import Route, route_from_dict

FORMAT = "priboot-dataset/1"


class RouteStatus(StrEnum):
    """A route's status in its record and the manifest (written as its value)."""

    COMPLETED = "completed"  # driven, kept, its shards written
    FILTERED = "filtered"  # driven and scored, below --min-ds: no shards
    FAILED = "failed"  # failed after every attempt
    PENDING = "pending"  # not driven yet (in the manifest only)


DONE = (RouteStatus.COMPLETED, RouteStatus.FILTERED)


def _percent(value: object, key: str, high: float = 100.0) -> float:
    """A score read back: a number within 0-`high` (NaN or 1e308 is a damaged record, never "DS nan")."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= high:
        raise ValueError(f"{key} must be a number within 0-{high:g}, got {value!r}")
    return float(value)


def shard_name(name: object) -> str:
    """A shard's name as a record gives it: a file name inside the dataset's shards directory,
    never a path (`../../victim.tar` is refused, and nothing is opened)."""
    name = check_file_name(name, "shard name")
    if not name.endswith(SHARD_SUFFIX):
        raise PribootError(f"shard name {name!r} is not a {SHARD_SUFFIX} file")
    return name


@dataclass(frozen=True)
class RouteScore:
    """How the driven route scored (lb2 by default: the job's rules)."""

    ds: float
    rc: float
    irs: float
    km: float
    infractions: dict[str, int]  # infraction kind -> count, scored or not
    end: str  # why the drive ended
    frames_driven: int
    duration_s: float
    # every infraction event of the drive (Infraction.to_dict, with "scored"), for reports
    events: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True)
class RouteRecord:
    """One route of a job: what was asked (its task), and what came of it."""

    task: RouteTask
    status: RouteStatus = RouteStatus.PENDING
    attempts: int = 0
    frames: int = 0  # stored frames (0 unless completed)
    shards: tuple[str, ...] = ()
    # None in records written before digests were kept: those shards are checked for presence only
    shard_digests: tuple[ShardDigest, ...] | None = ()
    bytes: int = 0
    score: RouteScore | None = None  # None until driven and scored
    error: str = ""  # why a failed route failed
    town: str = ""  # the town's short name (`Town.name`) once driven

    @property
    def id(self) -> str:
        return self.task.id

    @property
    def index(self) -> int:
        return self.task.index

    @property
    def route(self) -> Route:
        return self.task.route

    @property
    def done(self) -> bool:
        return self.status in DONE

    @property
    def density(self) -> str:
        return self.route.density

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            **self.task.to_dict(), "status": self.status.value, "attempts": self.attempts,
            "frames": self.frames, "shards": list(self.shards), "bytes": self.bytes,
            "seed": self.route.seed, "density": self.route.density,
        }  # fmt: skip
        if self.town:
            data["town"] = self.town
        if self.shard_digests is not None:
            data["shard_digests"] = [d.to_dict() for d in self.shard_digests]
        if self.score is not None:
            data.update({f.name: getattr(self.score, f.name) for f in fields(RouteScore)})
            data["events"] = list(self.score.events)
        if self.error:
            data["error"] = self.error
        return data

    @classmethod
    def from_dict(cls, data: Any, where: str) -> RouteRecord:
        """A record read from JSON; `where` (the file, or the manifest's route #i) names it in errors."""
        if not isinstance(data, dict):
            raise PribootError(f"{where}: a route record must be an object, got {type(data).__name__}")
        try:
            digests = data.get("shard_digests")
            score = None
            if "ds" in data:
                score = RouteScore(
                    ds=_percent(data["ds"], "ds"), rc=_percent(data["rc"], "rc"), irs=_percent(data["irs"], "irs"),
                    km=_percent(data["km"], "km", 1e6),
                    infractions={str(k): int(v) for k, v in data.get("infractions", {}).items()},
                    end=str(data.get("end", "")), frames_driven=int(data.get("frames_driven", 0)),
                    duration_s=float(data.get("duration_s", 0.0)),
                    events=tuple(dict(e) for e in data.get("events", [])),
                )  # fmt: skip
            task = RouteTask(
                int(data["index"]), str(data["id"]), route_from_dict(data["route"]), str(data["source"]),
                float(data["length_m"]),
            )
            return cls(
                task=task,
                status=RouteStatus(data["status"]),
                attempts=int(data.get("attempts", 0)),
                frames=int(data.get("frames", 0)),
                shards=tuple(shard_name(s) for s in data.get("shards", [])),
                shard_digests=None
                if digests is None
                else tuple(ShardDigest(shard_name(d["name"]), int(d["bytes"]), str(d["sha256"])) for d in digests),
                bytes=int(data.get("bytes", 0)),
                score=score,
                error=str(data.get("error", "")),
                town=str(data.get("town", "")),
            )
        except KeyError as exc:
            raise PribootError(f"{where}: the route record lacks {exc.args[0]!r}") from None
        except (TypeError, ValueError, AttributeError, PribootError) as exc:
            raise PribootError(f"{where}: a damaged route record ({exc})") from None


@dataclass(frozen=True)
class Manifest:
    """Every route of a dataset in job order, and what the stored frames hold."""

    fingerprint: str
    agent: str
    fields: tuple[str, ...]
    bev_presets: tuple[str, ...]
    every_n_steps: int
    box_columns: tuple[str, ...]
    routes: tuple[RouteRecord, ...] = field(default_factory=tuple)
    schema: SampleSchema | None = None  # what each field's arrays are (None: a manifest from before it was kept)

    @property
    def kept(self) -> tuple[RouteRecord, ...]:
        """The completed routes: the ones whose frames are stored."""
        return tuple(r for r in self.routes if r.status == RouteStatus.COMPLETED)

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.kept)

    @property
    def shards(self) -> tuple[str, ...]:
        return tuple(s for r in self.kept for s in r.shards)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "fingerprint": self.fingerprint, "agent": self.agent, "fields": list(self.fields),
            "bev_presets": list(self.bev_presets), "every_n_steps": self.every_n_steps,
            "box_columns": list(self.box_columns), "frames": self.frames, "shards": list(self.shards),
            "routes": [r.to_dict() for r in self.routes],
            **({"sample_schema": self.schema.to_dict()} if self.schema is not None else {}),
        }  # fmt: skip

    @classmethod
    def from_dict(cls, data: Any, where: str) -> Manifest:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise PribootError(f"{where}: not a {FORMAT} manifest")
        try:
            routes = data["routes"]
            if not isinstance(routes, list):
                raise TypeError("routes is not a list")
            return cls(
                fingerprint=str(data["fingerprint"]),
                agent=str(data["agent"]),
                fields=tuple(str(f) for f in data["fields"]),
                bev_presets=tuple(str(p) for p in data.get("bev_presets", [])),
                every_n_steps=int(data["every_n_steps"]),
                box_columns=tuple(str(c) for c in data["box_columns"]),
                routes=tuple(RouteRecord.from_dict(r, f"{where}: route #{i}") for i, r in enumerate(routes)),
                schema=SampleSchema.from_dict(data["sample_schema"], where) if "sample_schema" in data else None,
            )
        except KeyError as exc:
            raise PribootError(f"{where}: the manifest lacks {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise PribootError(f"{where}: a damaged manifest ({exc})") from None
