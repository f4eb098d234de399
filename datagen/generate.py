"""The generation job's coordinator: plan routes, skip the done ones, run the rest on a backend,
retry failures a bounded number of times, and keep the manifest current: after the first route to
finish, then at most every MANIFEST_EVERY_S, and when the job ends or stops (each route's own
record is written as it finishes, so a resumed job never depends on the manifest's age)."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from datagen.backends import make_backend
from datagen.job import JobSpec
from datagen.leftovers import job_parts, orphan_shards
from datagen.manifest import (
    RECORDS_DIR,
    DatasetLock,
    DatasetRecords,
    check_writable,
    claim_directory,
    write_failure,
    write_manifest,
)
from datagen.records import Manifest, RouteRecord
from datagen.shards import SHARDS_DIR
from datagen.tasks import RouteTask, plan_tasks
from priboot.sim.agent_file import is_agent_spec, load_agent

# Rewriting the whole manifest per route grows with the job: ~0.2 s at 50k routes (BENCHMARKS.md).
MANIFEST_EVERY_S = 5.0


@dataclass
class GenerateReport:
    out: Path
    manifest: Manifest
    skipped: int = 0
    ran: int = 0
    frames_written: int = 0
    duration_s: float = 0.0
    failed: list[RouteRecord] = field(default_factory=list)

    @property
    def frames_per_s(self) -> float:
        return self.frames_written / self.duration_s if self.duration_s > 0 else 0.0


def run_job(job: JobSpec, backend: str = "local", address: str | None = None, progress: bool = True) -> GenerateReport:
    job = job.with_absolute_paths()
    out = Path(job.out)
    check_checkpoint(job)  # every input is checked before the first route is driven
    tasks = plan_tasks(job, progress=progress)  # a bad town or route file leaves no directory behind
    fingerprint = job.fingerprint()
    with DatasetLock(out):
        check_writable([out])
        claim_directory(out, job, fingerprint)
        check_writable([out / SHARDS_DIR, out / RECORDS_DIR])
        route_ids = [t.id for t in tasks]
        for part in job_parts(out, route_ids):  # what a killed run was writing (only this job's names)
            part.unlink(missing_ok=True)
        records = DatasetRecords(out, job, fingerprint, tasks)
        # Shards no done route's record names (a job stopped between a route's shards and its
        # record) would sit beside the route's redo: twice the space. They go first.
        kept = {name for r in records.records.values() if r.done for name in r.shards}
        for orphan in orphan_shards(out / SHARDS_DIR, route_ids, kept):
            orphan.unlink(missing_ok=True)
        # Longest routes first: the last routes to finish are short ones, so workers idle less.
        pending = deque(sorted((t for t in tasks if not records.is_done(t)), key=lambda t: -t.length_m))
        report = GenerateReport(out, records.manifest(), skipped=len(tasks) - len(pending))
        write_manifest(out, report.manifest)
        if pending:
            _run(job, records, pending, report, backend, address, progress)
        return report


def check_checkpoint(job: JobSpec) -> None:
    """The expert's checkpoint loads (when the job uses the expert), and a user's agent: a junk
    file is one line naming it now, not a retried failure on every route."""
    if job.agent == "expert" or "expert" in job.store.fields:
        from priboot.expert.checkpoint import load_checkpoint

        load_checkpoint(job.checkpoint or None)
    if is_agent_spec(job.agent):  # a user's agent file loads and makes an agent, here, once
        load_agent(job.agent, job.agent_config or None, job.agent_timeout_s)


def _run(
    job: JobSpec, records: DatasetRecords, pending: deque[RouteTask], report: GenerateReport,
    backend_name: str, address: str | None, progress: bool,
) -> None:  # fmt: skip
    out = report.out
    started = time.perf_counter()
    bar = tqdm(total=len(records.tasks), initial=report.skipped, desc="generating", unit="route", disable=not progress)
    backend = make_backend(backend_name, job, str(out), address)
    in_flight = 0
    retry: deque[tuple[RouteTask, int]] = deque()
    written_at_s = -MANIFEST_EVERY_S  # when the manifest was last written, since the start
    try:
        while pending or retry or in_flight:
            while in_flight < backend.slots and (retry or pending):
                task, attempt = retry.popleft() if retry else (pending.popleft(), 1)
                backend.submit(task, attempt)
                in_flight += 1
            for task, attempt, record, error in backend.finished():
                in_flight -= 1
                if record is None:
                    if attempt <= job.retries:
                        bar.write(f"priboot: route {task.id} failed (attempt {attempt}), retrying: {error}")
                        retry.append((task, attempt + 1))
                        continue
                    record = write_failure(out, task, attempt, error or "unknown error")
                    report.failed.append(record)
                    bar.write(f"priboot: route {task.id} failed after {attempt} attempts: {error}")
                report.ran += 1
                report.frames_written += record.frames
                records.add(record)
                elapsed = time.perf_counter() - started
                if elapsed - written_at_s >= MANIFEST_EVERY_S or not (pending or retry or in_flight):
                    report.manifest = records.manifest()
                    write_manifest(out, report.manifest)
                    written_at_s = elapsed
                bar.set_postfix(frames=report.frames_written, fps=f"{report.frames_written / max(elapsed, 1e-9):.0f}")
                bar.update()
    except BaseException:
        backend.abort()
        report.manifest = records.manifest()  # the routes' own records are on disk already; this is the summary
        write_manifest(out, report.manifest)
        raise
    else:
        backend.close()
    finally:
        bar.close()
        report.duration_s = time.perf_counter() - started
