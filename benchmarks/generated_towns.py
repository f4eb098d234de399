"""Generated towns: build time per town and SUMO's own driver (the autopilot) on them.

    python benchmarks/generated_towns.py [--towns 20] [--routes 5] [--min-length-m 300] [--families grid,...]

For each family, towns gen:<family>:0 .. <towns - 1> are built (from scratch: a private cache)
and the autopilot drives `--routes` sampled routes of each at `regular` density. A town where
SUMO's driver crashes, deadlocks (blocked) or cannot get routes is a generator bug: they are
counted in the `failed` and `blocked` columns. Prints one table.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

os.environ["PRIBOOT_CACHE_DIR"] = tempfile.mkdtemp(prefix="priboot-bench-gen-")  # builds are timed from scratch

from metrics.results import score_outcome  # noqa: E402
from metrics.rules import rule_set  # noqa: E402
from priboot.map.town import Town  # noqa: E402
from priboot.report.table import format_table  # noqa: E402
from priboot.sim.agents import make_agent  # noqa: E402
from priboot.sim.routes import sample_routes  # noqa: E402
from priboot.sim.runner import drive_route  # noqa: E402
from priboot.towns.build import build_generated_town  # noqa: E402
from priboot.towns.generated import FAMILIES  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--towns", type=int, default=20)
    parser.add_argument("--routes", type=int, default=5)
    parser.add_argument("--min-length-m", type=float, default=300.0)
    parser.add_argument("--families", default=",".join(FAMILIES))
    args = parser.parse_args()
    rows, everything = [], []
    for family in args.families.split(","):
        builds, km, ds, rc, failed, blocked = [], [], [], [], [], 0
        for seed in range(args.towns):
            name = f"gen:{family}:{seed}"
            started = time.perf_counter()
            try:
                build_generated_town(name)
                builds.append(time.perf_counter() - started)
                town = Town.load(name)
                km.append(town.total_road_length_m / 1000)
                for route in sample_routes(town, args.routes, args.min_length_m, seed, "regular"):
                    result = drive_route(town, route, make_agent("autopilot"))
                    score = score_outcome(result.outcome, rule_set("lb2"), 1.0).score
                    ds.append(score.driving_score)
                    rc.append(score.route_completion_pct)
                    blocked += result.end_reason == "vehicle_blocked"
            except Exception as exc:  # a generator bug: counted and named, the benchmark goes on
                failed.append(f"{name}: {type(exc).__name__}: {exc}")
        everything += ds
        mean = {key: f"{np.mean(values):.2f}" if values else "-" for key, values in
                (("build", builds), ("km", km), ("ds", ds), ("rc", rc))}  # fmt: skip
        rows.append([family, len(builds), mean["build"], mean["km"], mean["ds"], mean["rc"], len(ds), blocked,
                     len(failed)])  # fmt: skip
        for line in failed:
            print(f"failed: {line}", flush=True)
        print(f"{family}: done", flush=True)
    headers = ["family", "towns built", "build s", "road km", "autopilot DS", "RC", "routes", "blocked", "failed"]
    print(format_table(headers, rows))
    print(f"all families: autopilot DS {np.mean(everything):.1f} over {len(everything)} routes")


if __name__ == "__main__":
    main()
