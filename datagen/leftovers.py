"""What a stopped run of a generation job left in its dataset directory, and nothing else.

A run writes few kinds of names, and a resume may delete only those, for the routes the job
owns: a user's `shards/my-backup.tar` or `notes.part` beside the dataset is never touched.

    DIR/.{manifest.json,job.json,job.toml}.XXXXXXXX.part   (logs.atomic temporaries)
    DIR/routes/.<route>.json.XXXXXXXX.part
    DIR/shards/<route>-NNN.tar.part                        (a route's shards being written)
    DIR/shards/.<route>-NNN.tar.idx.XXXXXXXX.part
    DIR/**/.write-probe-XXXXXXXX.part                      (manifest.check_writable)
    DIR/shards/<route>-NNN.tar[.idx] that no done route's record names (orphans)
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from pathlib import Path

from datagen.manifest import MANIFEST, PROBE_PREFIX, RECORDS_DIR
from datagen.shards import INDEX_SUFFIX, PART_SUFFIX, SHARD_SUFFIX, SHARDS_DIR
from logs.atomic import temporary_target

ROOT_FILES = frozenset({MANIFEST, "job.json", "job.toml"})
_SHARD_NAME = re.compile(r"(?P<route>.+)-\d{3,}\.tar")
_PROBE = re.compile(re.escape(PROBE_PREFIX) + r"[a-z0-9_]{8}" + re.escape(PART_SUFFIX))


def shard_route(name: str) -> str | None:
    """The route id in a shard's file name (`<route>-NNN.tar`, its index `.tar.idx`), or None."""
    match = _SHARD_NAME.fullmatch(name.removesuffix(INDEX_SUFFIX))
    return match["route"] if match else None


def _parts(directory: Path, ours: Callable[[str], bool]) -> list[Path]:
    """The `.part` files in `directory` that this job wrote: a probe, or the temporary of a name
    `ours` accepts (a shard's own `<name>.part` or a `logs.atomic` temporary)."""
    if not directory.is_dir():
        return []
    found = []
    for path in directory.iterdir():
        name = path.name
        if not name.endswith(PART_SUFFIX) or not path.is_file():
            continue
        target = temporary_target(name)
        if _PROBE.fullmatch(name) or ours(name.removesuffix(PART_SUFFIX)) or (target is not None and ours(target)):
            found.append(path)
    return found


def job_parts(directory: Path, route_ids: Iterable[str]) -> list[Path]:
    """The partly written files a killed run of the job (routes `route_ids`) left, sorted."""
    routes = set(route_ids)
    records = {f"{r}.json" for r in routes}

    def shard_of_ours(name: str) -> bool:
        return name.endswith((SHARD_SUFFIX, SHARD_SUFFIX + INDEX_SUFFIX)) and shard_route(name) in routes

    return sorted([*_parts(directory, ROOT_FILES.__contains__), *_parts(directory / RECORDS_DIR, records.__contains__),
                   *_parts(directory / SHARDS_DIR, shard_of_ours)])  # fmt: skip


def orphan_shards(directory: Path, route_ids: Iterable[str], kept: set[str]) -> list[Path]:
    """The whole shards (and their indexes) of the job's routes in `directory` (a dataset's
    shards/) that no kept route's record names: what a job stopped between a route's shards and
    its record (a full disk, a kill) leaves. Files of other names are not the job's: never listed."""
    if not directory.is_dir():
        return []
    routes = set(route_ids)
    return sorted(p for p in directory.iterdir()
                  if p.name.endswith((SHARD_SUFFIX, SHARD_SUFFIX + INDEX_SUFFIX)) and p.is_file()
                  and shard_route(p.name) in routes and p.name.removesuffix(INDEX_SUFFIX) not in kept)  # fmt: skip
