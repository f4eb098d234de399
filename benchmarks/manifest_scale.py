"""The head's cost per finished route as a job grows: rebuilding and rewriting the dataset
manifest (what `priboot generate` does as routes finish), for jobs of 1k, 10k and 100k routes.

    python benchmarks/manifest_scale.py [--routes 1000,10000,100000]

The routes are copies of the default job's first route (distinct ids), each with a completed
record of 900 frames and one shard, so the manifest is as large as a real one of that size.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from datagen.job import JobSpec
from datagen.manifest import DatasetRecords, task_record, write_manifest
from datagen.records import RouteScore, RouteStatus
from datagen.tasks import plan_tasks

SCORE = RouteScore(ds=64.0, rc=100.0, irs=60.0, km=0.5, infractions={}, end="completed", frames_driven=900,
                   duration_s=3.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--routes", default="1000,10000,100000")
    args = parser.parse_args()
    job = JobSpec()
    first = plan_tasks(job)[0]
    print(f"{'routes':>8} {'manifest MB':>12} {'rebuild + write ms':>19} {'routes/s the head could finish':>31}")
    for n in (int(x) for x in args.routes.split(",")):
        tasks = [dataclasses.replace(first, index=i, id=f"r{i:07d}") for i in range(n)]
        with tempfile.TemporaryDirectory() as tmp:
            records = DatasetRecords(Path(tmp), job, "x" * 16, tasks)
            for t in tasks:
                records.add(task_record(t, status=RouteStatus.COMPLETED, frames=900, shards=(f"{t.id}-000000.tar",),
                                        score=SCORE))  # fmt: skip
            t0 = time.perf_counter()
            manifest = records.manifest()
            write_manifest(Path(tmp), manifest)
            seconds = time.perf_counter() - t0
            size = (Path(tmp) / "manifest.json").stat().st_size
        print(f"{n:>8} {size / 1e6:>12.1f} {seconds * 1e3:>19.1f} {1 / seconds:>31.1f}")


if __name__ == "__main__":
    main()
