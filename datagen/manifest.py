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
from pathlib import Path
from typing import Any

import orjson

from datagen.job import JobSpec, job_toml
from datagen.records import Manifest, RouteRecord, RouteStatus
from datagen.samples import BOX_COLUMNS
from datagen.schema import job_schema
from datagen.shards import PART_SUFFIX, SHARD_SUFFIX, SHARDS_DIR, shard_problem
from datagen.tasks import RouteTask
from logs.atomic import write_atomically
from logs.errors import PribootError

MANIFEST = "manifest.json"

RECORDS_DIR = "routes"  # a dataset directory's route records, one JSON each
PROBE_PREFIX = ".write-probe-"  # check_writable's probe files (datagen.leftovers knows them)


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
            fd, probe = tempfile.mkstemp(dir=directory, prefix=PROBE_PREFIX, suffix=PART_SUFFIX)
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


def record_path(directory: Path, task_id: str) -> Path:
    return directory / RECORDS_DIR / f"{task_id}.json"


def read_record(directory: Path, task_id: str) -> RouteRecord:
    """A route's record; a one-line error naming the file when it is missing or damaged."""
    path = record_path(directory, task_id)
    try:
        data = orjson.loads(path.read_bytes())
    except OSError as exc:
        raise PribootError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except orjson.JSONDecodeError as exc:
        raise PribootError(f"{path}: not valid JSON ({exc})") from None
    return RouteRecord.from_dict(data, str(path))


def _done_record(directory: Path, task_id: str) -> RouteRecord | None:
    try:
        return read_record(directory, task_id)
    except PribootError:  # none, or unreadable (atomic writes make that unlikely): not done
        return None


def record_problems(directory: Path, record: RouteRecord) -> list[str]:
    """What is wrong with a done route's shards on disk: missing, cut short, overwritten (a
    record of before digests were kept is checked for its shards' presence only)."""
    shards = directory / SHARDS_DIR
    if record.shard_digests is None:
        return [f"{name} is missing" for name in record.shards if not (shards / name).is_file()]
    if tuple(d.name for d in record.shard_digests) != record.shards:
        return ["its record's shard list and digests disagree"]
    return [p for d in record.shard_digests if (p := shard_problem(shards / d.name, d.to_dict())) is not None]


def task_record(task: RouteTask, **outcome: Any) -> RouteRecord:
    """The record of a task, with what came of it (status, frames, score, ...)."""
    return RouteRecord(task, **outcome)


def write_record(directory: Path, record: RouteRecord) -> None:
    _write_json(record_path(directory, record.id), record.to_dict())


def write_failure(directory: Path, task: RouteTask, attempts: int, error: str) -> RouteRecord:
    record = task_record(task, status=RouteStatus.FAILED, attempts=attempts, error=error)
    write_record(directory, record)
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
        self.records: dict[str, RouteRecord] = {}
        for task in tasks:
            record = _done_record(directory, task.id)
            if record is not None and not (record.done and record_problems(directory, record)):
                self.records[task.id] = record  # (a done route whose shards are missing or damaged is redone)

    def is_done(self, task: RouteTask) -> bool:
        record = self.records.get(task.id)
        return record is not None and record.done

    def add(self, record: RouteRecord) -> None:
        self.records[record.id] = record

    def manifest(self) -> Manifest:
        store = self.job.store
        return Manifest(
            fingerprint=self.fingerprint,
            agent=self.job.agent,
            fields=tuple(store.fields),
            bev_presets=tuple(store.bev_presets) if "bev" in store.fields else (),
            every_n_steps=store.every_n_steps,
            box_columns=tuple(BOX_COLUMNS),
            routes=tuple(self.records.get(t.id) or task_record(t) for t in self.tasks),
            schema=job_schema(tuple(store.fields), tuple(store.bev_presets), len(BOX_COLUMNS)),
        )


def write_manifest(directory: Path, manifest: Manifest) -> None:
    _write_json(directory / MANIFEST, manifest.to_dict())


def read_manifest(directory: Path) -> Manifest:
    path = directory / MANIFEST
    try:
        data = orjson.loads(path.read_bytes())
    except FileNotFoundError:
        raise PribootError(f"{directory}: no {MANIFEST}; not a dataset written by priboot generate") from None
    except orjson.JSONDecodeError as exc:
        raise PribootError(f"{path}: not valid JSON ({exc})") from None
    return Manifest.from_dict(data, str(path))


def dataset_bytes(directory: Path) -> int:
    shards = directory / SHARDS_DIR
    return sum(p.stat().st_size for p in shards.glob(f"*{SHARD_SUFFIX}")) if shards.is_dir() else 0
