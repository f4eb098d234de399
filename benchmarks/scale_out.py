"""Scale-out on one machine: the same generation job with 1 local worker, 2 local workers, on a
2-node Ray cluster (two raylets on this machine, one CPU each), and with --ray-nodes 8 on a
simulated 8-raylet cluster too (eight raylets of one CPU each on this machine's cores: what
8 machines' scheduling and transfers cost, not their speed), in one run.

    python benchmarks/scale_out.py [--routes 8] [--min-length-m 400] [--density regular] [--seed 11] [--ray-nodes 8]

Prints wall-clock frames/s for each, the 1 -> 2 worker scaling, Ray's overhead against the
local pool (wall clock, same job, same cores), and whether the three datasets' shards are the
same bytes (the job is deterministic whatever runs it). Needs `pip install 'priboot[ray]'`.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from generate import benchmark_job  # the same job as benchmarks/generate.py

from datagen.job import JobSpec
from datagen.local_ray import local_cluster


def _shards_digest(out: Path) -> str:
    h = hashlib.sha256()
    for shard in sorted(out.rglob("*.tar")):
        h.update(shard.name.encode())
        h.update(shard.read_bytes())
    return h.hexdigest()[:16]


def _run(job: JobSpec, backend: str, address: str | None = None) -> dict:
    from datagen.generate import run_job

    started = time.perf_counter()
    report = run_job(job, backend=backend, address=address, progress=False)
    wall = time.perf_counter() - started
    frames = report.manifest.frames
    return {"frames": frames, "wall_s": wall, "fps": frames / wall, "digest": _shards_digest(Path(job.out))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ray-nodes", type=int, default=0, help="also run on a simulated cluster of this many "
                        "one-CPU raylets (default: none beyond the 2-node one)")  # fmt: skip
    job, args = benchmark_job(parser)
    root = Path(tempfile.mkdtemp(prefix="priboot-bench-scale-"))
    cores = sorted(os.sched_getaffinity(0))[:2]
    results = {}
    try:
        os.sched_setaffinity(0, {cores[0]})
        results["local, 1 worker"] = _run(replace(job, out=str(root / "one"), workers=1), "local")
        os.sched_setaffinity(0, set(cores))
        results["local, 2 workers"] = _run(replace(job, out=str(root / "two"), workers=2), "local")
        with local_cluster(nodes=2, cpus_per_node=1) as address:
            results["Ray, 2 nodes x 1 CPU"] = _run(replace(job, out=str(root / "ray"), workers=2), "ray", address)
        if args.ray_nodes:
            with local_cluster(nodes=args.ray_nodes, cpus_per_node=1) as address:
                name = f"Ray, {args.ray_nodes} nodes x 1 CPU"
                results[name] = _run(replace(job, out=str(root / "ray-n"), workers=args.ray_nodes), "ray", address)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"{'run':<22} {'frames':>7} {'wall s':>7} {'frames/s':>9}  shards sha256")
    for name, r in results.items():
        print(f"{name:<22} {r['frames']:>7} {r['wall_s']:>7.1f} {r['fps']:>9.0f}  {r['digest']}")
    one, two, ray = list(results.values())[:3]
    print(f"scaling 1 -> 2 local workers: {two['fps'] / one['fps']:.2f}x")
    print(f"Ray against the local pool (2 workers): {ray['wall_s'] / two['wall_s']:.2f}x the wall time "
          f"({ray['wall_s'] - two['wall_s']:+.1f} s)")  # fmt: skip
    same = len({r["digest"] for r in results.values()}) == 1
    print(f"the same shard bytes from all {len(results)}: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
