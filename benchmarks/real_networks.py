"""The real-world networks that ship with SUMO: size, junctions by control, load time, the
static raster memory, and SUMO's own driver (the autopilot) on 5 routes of each.

    python benchmarks/real_networks.py [--routes 5] [--min-length-m 400] [--seed 0]

Prints one table. Load time is `Town.load` (parse + arrays); rasters are the drivable-area
bitmap the layout rule reads and the static BEV planes of the `default` preset (both built
once per town and process). DS/RC are means over the routes at `regular` density, lb2.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from metrics.results import score_outcome
from metrics.rules import rule_set
from priboot.agents import make_agent
from priboot.bev.config import preset
from priboot.bev.static import static_layers
from priboot.routes import sample_routes
from priboot.runner import drive_route
from priboot.table import format_table
from priboot.town import Town
from priboot.towns.sumo_networks import NETWORKS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--routes", type=int, default=5)
    parser.add_argument("--min-length-m", type=float, default=400.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = []
    for name in NETWORKS:
        started = time.perf_counter()
        town = Town.load(f"sumo:{name}")
        load_s = time.perf_counter() - started
        xmin, ymin, xmax, ymax = town.bounds_m
        drivable_mb = town.drivable_area.bits.nbytes / 1e6
        started = time.perf_counter()
        static_mb = static_layers(town, preset("default"), use_disk=False).memory_bytes / 1e6
        static_s = time.perf_counter() - started
        controls = Counter(j.type for j in town.junctions.values() if j.type not in ("internal", "dead_end"))
        scores = []
        for route in sample_routes(town, args.routes, args.min_length_m, args.seed, "regular"):
            result = drive_route(town, route, make_agent("autopilot"))
            scores.append(score_outcome(result.outcome, rule_set("lb2"), 1.0).score)
        ds = np.mean([s.driving_score for s in scores])
        rc = np.mean([s.route_completion_pct for s in scores])
        junctions = ", ".join(f"{kind} {n}" for kind, n in controls.most_common())
        rows.append([f"sumo:{name}", f"{town.total_road_length_m / 1000:.1f}", f"{xmax - xmin:.0f} x {ymax - ymin:.0f}",
                     junctions, f"{load_s:.2f}", f"{drivable_mb:.1f}", f"{static_mb:.1f} ({static_s:.1f} s)",
                     f"{ds:.1f}", f"{rc:.1f}"])  # fmt: skip
        print(f"{name}: done", flush=True)
    headers = ["network", "road km", "extent m", "junctions by control", "load s", "drivable MB",
               "static BEV MB (build)", f"autopilot DS ({args.routes} routes)", "RC"]  # fmt: skip
    print(format_table(headers, rows))


if __name__ == "__main__":
    main()
