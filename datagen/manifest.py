"""A dataset directory: the job that made it, one record per route, and the manifest.

    DIR/job.toml          a copy of the job (documented TOML)
    DIR/job.json          the job and its fingerprint, which a rerun must match to resume
    DIR/routes/<id>.json  a route's record, written (atomically) after its shards are in place
    DIR/shards/<id>-NNN.tar
    DIR/manifest.json     every route in job order: status, DS, IRS, frames, shards, seed, ...
    DIR/.lock             held by the running job (a second one is refused)

Records are the truth: the manifest is rebuilt from them, so a job killed between the two
loses nothing.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Sequence
from enum import StrEnum
from pathlib import Path
from typing import Any

import orjson

from datagen.job import JobSpec, job_toml
from datagen.samples import BOX_COLUMNS
from datagen.shards import PART_SUFFIX, SHARD_SUFFIX, SHARDS_DIR, shard_problem
from datagen.tasks import RouteTask
from logs.atomic import write_atomically
from logs.errors import PribootError

MANIFEST = "manifest.json"
FORMAT = "priboot-dataset/1"


class RouteStatus(StrEnum):
    """A route's status in its record and the manifest (written as its value)."""

    COMPLETED = "completed"  # driven, kept, its shards written
    FILTERED = "filtered"  # driven and scored, below --min-ds: no shards
    FAILED = "failed"  # failed after every attempt
    PENDING = "pending"  # not driven yet (in the manifest only)


DONE = (RouteStatus.COMPLETED, RouteStatus.FILTERED)

RECORDS_DIR = "routes"  # a dataset directory's route records, one JSON each


class DatasetLock:
    """An exclusive lock on a dataset directory; the kernel drops it if the job dies."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / ".lock"
        self._fd: int | None = None

    def __enter__(self) -> DatasetLock:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise unwritable(self.path.parent, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise PribootError(
                f"{self.path.parent} is being written by another priboot generate (pid {holder}); wait for it or "
                "use another output directory"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def unwritable(directory: Path, exc: OSError) -> PribootError:
    return PribootError(f"{directory}: cannot write the dataset there ({exc.strerror or exc}); "
                        "give a writable output directory (--out)")  # fmt: skip


def check_writable(directories: Sequence[Path]) -> None:
    """Create each directory and a file in it, or fail now with one line: before any route is
    driven, not after every route has been driven `retries` + 1 times."""
    for directory in directories:
        try:
            directory.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=directory, prefix=".write-probe-", suffix=PART_SUFFIX)
            os.close(fd)
            os.unlink(probe)
        except OSError as exc:
            raise unwritable(directory, exc) from None


def claim_directory(directory: Path, job: JobSpec, fingerprint: str) -> None:
    """Make `directory` this job's, or check that it already is (a rerun resumes)."""
    stamp = directory / "job.json"
    if stamp.is_file():
        try:
            theirs = orjson.loads(stamp.read_bytes())["fingerprint"]
        except (orjson.JSONDecodeError, KeyError, TypeError):
            raise PribootError(f"{stamp}: unreadable; not a priboot dataset directory?") from None
        if theirs != fingerprint:
            raise PribootError(
                f"{directory} holds the dataset of another job (fingerprint {theirs}, this job {fingerprint}); "
                "give another output directory or delete it"
            )
        return
    if directory.is_dir() and any(p.name != ".lock" for p in directory.iterdir()):
        raise PribootError(f"{directory} is not empty and holds no priboot dataset; give another output directory")
    write_atomically(
        directory / "job.toml", job_toml(job, f"the job that generated this dataset ({fingerprint})").encode()
    )
    write_atomically(
        stamp, orjson.dumps({"fingerprint": fingerprint, "job": job.to_dict()}, option=orjson.OPT_INDENT_2)
    )


def _read_record(directory: Path, task_id: str) -> dict[str, Any] | None:
    try:
        return orjson.loads((directory / RECORDS_DIR / f"{task_id}.json").read_bytes())
    except (FileNotFoundError, orjson.JSONDecodeError):  # unreadable cannot happen with atomic writes: not done
        return None


def record_problems(directory: Path, record: dict[str, Any]) -> list[str]:
    """What is wrong with a done route's shards on disk: missing, cut short, overwritten (a
    record of before digests were kept is checked for its shards' presence only)."""
    shards = directory / SHARDS_DIR
    digests = record.get("shard_digests")
    if digests is None:
        return [f"{name} is missing" for name in record.get("shards", []) if not (shards / name).is_file()]
    if [d.get("name") for d in digests] != record.get("shards", []):
        return ["its record's shard list and digests disagree"]
    return [problem for d in digests if (problem := shard_problem(shards / d["name"], d)) is not None]


def write_failure(directory: Path, task: RouteTask, attempts: int, error: str) -> dict[str, Any]:
    record = {**task.to_dict(), "status": RouteStatus.FAILED, "attempts": attempts, "error": error, "frames": 0,
              "shards": []}  # fmt: skip
    _write_json(directory / RECORDS_DIR / f"{task.id}.json", record)
    return record


def _write_json(path: Path, data: dict[str, Any]) -> None:
    try:
        write_atomically(path, orjson.dumps(data, option=orjson.OPT_INDENT_2))
    except OSError as exc:  # disk full, read-only, ...: one line, and the job stops
        raise unwritable(path.parent, exc) from None


class DatasetRecords:
    """The routes' records of a dataset directory, read once when the job starts and kept
    current as routes finish; the manifest is made from them."""

    def __init__(self, directory: Path, job: JobSpec, fingerprint: str, tasks: Sequence[RouteTask]) -> None:
        self.directory, self.job, self.fingerprint, self.tasks = directory, job, fingerprint, tasks
        self.records: dict[str, dict[str, Any]] = {}
        for task in tasks:
            record = _read_record(directory, task.id)
            if record is not None and not (record.get("status") in DONE and record_problems(directory, record)):
                self.records[task.id] = record  # (a done route whose shards are missing or damaged is redone)

    def is_done(self, task: RouteTask) -> bool:
        return self.records.get(task.id, {}).get("status") in DONE

    def add(self, record: dict[str, Any]) -> None:
        self.records[record["id"]] = record

    def manifest(self) -> dict[str, Any]:
        routes = [self.records.get(t.id) or {**t.to_dict(), "status": RouteStatus.PENDING, "frames": 0, "shards": []}
                  for t in self.tasks]  # fmt: skip
        kept = [r for r in routes if r["status"] == RouteStatus.COMPLETED]
        store = self.job.store
        return {
            "format": FORMAT,
            "fingerprint": self.fingerprint,
            "agent": self.job.agent,
            "fields": list(store.fields),
            "bev_presets": list(store.bev_presets) if "bev" in store.fields else [],
            "every_n_steps": store.every_n_steps,
            "box_columns": list(BOX_COLUMNS),
            "frames": sum(r["frames"] for r in kept),
            "shards": [s for r in kept for s in r["shards"]],
            "routes": routes,
        }


def write_manifest(directory: Path, manifest: dict[str, Any]) -> None:
    _write_json(directory / MANIFEST, manifest)


def read_manifest(directory: Path) -> dict[str, Any]:
    path = directory / MANIFEST
    try:
        manifest = orjson.loads(path.read_bytes())
    except FileNotFoundError:
        raise PribootError(f"{directory}: no {MANIFEST}; not a dataset written by priboot generate") from None
    except orjson.JSONDecodeError as exc:
        raise PribootError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise PribootError(f"{path}: not a {FORMAT} manifest")
    return manifest


def dataset_bytes(directory: Path) -> int:
    shards = directory / SHARDS_DIR
    return sum(p.stat().st_size for p in shards.glob(f"*{SHARD_SUFFIX}")) if shards.is_dir() else 0
