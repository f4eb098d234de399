"""End-to-end dataset generation: stored frames/s per core, 1 -> 2 worker scaling, bytes per
frame, peak memory per worker.

    python benchmarks/generate.py [--routes 8] [--min-length-m 400] [--density regular] [--seed 11]

Runs the same job (the default store preset: BEV `default`, measurements, expert, boxes,
signals; the shipped expert driving) twice into fresh directories: with 1 worker pinned to
one core, then with 2 workers on two cores. Figures include everything a user waits for
(process start, town load, SUMO, BEV, expert inference on CPU, scoring, encoding, writing);
"per route" figures are from the routes' own wall times (no start-up).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from datagen.generate import run_job
from datagen.job import JobSpec, RouteSpec
from datagen.manifest import dataset_bytes


def _run(job: JobSpec, cores: set[int]) -> dict:
    os.sched_setaffinity(0, cores)  # workers inherit it
    started = time.perf_counter()
    report = run_job(job, progress=False)
    wall = time.perf_counter() - started
    routes = report.manifest.kept
    frames = report.manifest.frames
    return {
        "workers": job.workers,
        "frames": frames,
        "wall_s": wall,
        "fps": frames / wall,
        "fps_routes": frames / sum(r.score.duration_s for r in routes if r.score) * job.workers,
        "bytes_per_frame": dataset_bytes(Path(job.out)) / max(frames, 1),
    }


def benchmark_job(parser: argparse.ArgumentParser) -> tuple[JobSpec, argparse.Namespace]:
    """The generation benchmarks' job (8 routes of >= 400 m on grid at regular, seed 11), from
    the options it adds to `parser`."""
    parser.add_argument("--routes", type=int, default=8)
    parser.add_argument("--min-length-m", type=float, default=400.0)
    parser.add_argument("--density", default="regular")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--workers", default="1,2", help="worker counts to run, each on min(N, cores) cores "
                        "(default 1,2; 1 pinned to one core)")  # fmt: skip
    args = parser.parse_args()
    routes = RouteSpec(densities=(args.density,), seeds=(args.seed,), count=args.routes, min_length_m=args.min_length_m)
    return JobSpec(routes=routes), args


def main() -> None:
    job, args = benchmark_job(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    counts = [int(n) for n in args.workers.split(",")]
    root = Path(tempfile.mkdtemp(prefix="priboot-bench-gen-"))
    cores = sorted(os.sched_getaffinity(0))
    runs, peak_mb = [], 0.0
    try:
        for n in counts:
            runs.append(_run(replace(job, out=str(root / f"w{n}"), workers=n), set(cores[: min(n, len(cores))])))
            peak_mb = max(peak_mb, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    for r in runs:
        used = min(r["workers"], len(cores))
        print(f"{r['workers']} worker(s) on {used} core(s): {r['frames']} frames in {r['wall_s']:.1f} s = "
              f"{r['fps']:.0f} frames/s ({r['fps'] / used:.0f} per core); within routes "
              f"{r['fps_routes'] / r['workers']:.0f} frames/s per worker")  # fmt: skip
    for r in runs[1:]:
        print(f"scaling 1 -> {r['workers']} workers: {r['fps'] / runs[0]['fps']:.2f}x (wall clock)")
    print(f"bytes per stored frame: {runs[0]['bytes_per_frame'] / 1e3:.1f} KB")
    print(f"peak memory per worker: {peak_mb:.0f} MB (max RSS of any worker process)")


if __name__ == "__main__":
    main()
