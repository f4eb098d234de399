"""`priboot dataset verify`: check a dataset end to end, from the manifest down to the bytes of
every shard, without trusting any one file's word for another's."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from datagen.dataset import dataset_schema
from datagen.leftovers import job_parts, orphan_shards
from datagen.manifest import read_manifest, read_record, record_problems
from datagen.records import RouteStatus
from datagen.samples import decode_sample
from datagen.schema import SampleSchema
from datagen.shards import SHARDS_DIR, index_shard, iter_shard, scan_shard
from logs.errors import PribootError


@dataclass
class VerifyReport:
    routes: int = 0
    shards: int = 0
    frames: int = 0
    bytes: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _recorded_shards(directory: Path, route_id: str) -> tuple[str, ...]:
    """The shards a route's own record names (a record newer than the manifest counts too)."""
    try:
        record = read_record(directory, route_id)
    except PribootError:
        return ()
    return record.shards if record.status == RouteStatus.COMPLETED else ()


def verify_dataset(directory: Path, progress: bool = True, deep: bool = False) -> VerifyReport:
    """Every kept route: its record agrees with the manifest; its shards are the bytes it wrote
    (size and sha256), readable tars whose sidecar index agrees with their headers, and hold
    the frames the record counts. Left-over `.part` files of the job are reported too. `deep`:
    every sample is decoded as well, against the dataset's schema (dtypes, shapes, sizes before
    decompression, finite labels): the bytes a route wrote can still be bytes no reader accepts."""
    manifest = read_manifest(directory)
    schema = dataset_schema(directory, manifest) if deep else None
    report = VerifyReport()
    for route in tqdm(manifest.kept, desc="verifying", unit="route", disable=not progress):
        report.routes += 1
        rid = route.id
        try:
            record = read_record(directory, rid)
        except PribootError as exc:
            report.problems.append(f"route {rid}: its record cannot be read ({exc})")
            continue
        if record.status != RouteStatus.COMPLETED or record.shards != route.shards:
            report.problems.append(f"route {rid}: its record and the manifest disagree")
        damaged = record_problems(directory, record)
        report.problems += [f"route {rid}: {problem}" for problem in damaged]
        if damaged:
            continue
        frames = 0
        for name in record.shards:
            shard = directory / SHARDS_DIR / name
            report.shards += 1
            report.bytes += shard.stat().st_size
            try:
                samples = scan_shard(shard)
            except PribootError as exc:
                report.problems.append(f"route {rid}: {exc}")
                continue
            if index_shard(shard) != samples:
                report.problems.append(f"route {rid}: {name}.idx does not describe {name}")
            frames += len(samples)
            if schema is not None:
                report.problems += [f"route {rid}: {problem}" for problem in _sample_problems(shard, schema)]
        report.frames += frames
        if frames != record.frames:
            report.problems.append(f"route {rid}: its shards hold {frames} frames, its record says {record.frames}")
    if report.frames != manifest.frames:
        report.problems.append(f"the manifest counts {manifest.frames} frames, the shards hold {report.frames}")
    named = {name for r in manifest.routes for name in _recorded_shards(directory, r.id)}
    route_ids = [r.id for r in manifest.routes]
    for orphan in orphan_shards(directory / SHARDS_DIR, route_ids, named):
        report.problems.append(f"{orphan.relative_to(directory)}: no kept route's record names it (an orphan of a "
                               "stopped job; the next run of the job deletes it)")  # fmt: skip
    for part in job_parts(directory, route_ids):
        report.problems.append(f"{part.relative_to(directory)}: a partly written file (the next run deletes it)")
    return report


SAMPLE_PROBLEMS_SHOWN = 3  # per shard: the rest are counted


def _sample_problems(shard: Path, schema: SampleSchema) -> list[str]:
    """Why samples of `shard` cannot be read, the first few by key and the rest counted."""
    problems = []
    for key, members in iter_shard(shard):
        try:
            decode_sample(members, None, schema)
        except PribootError as exc:
            problems.append(f"{shard.name}: {key}.{exc}")
    shown = problems[:SAMPLE_PROBLEMS_SHOWN]
    if len(problems) > len(shown):
        shown.append(f"{shard.name}: {len(problems) - len(shown)} more samples cannot be read")
    return shown
