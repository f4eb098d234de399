"""The real-world networks that ship with SUMO: size, junctions by control, load time, the
static raster memory, and SUMO's own driver (the autopilot) on 5 routes of each.

    python benchmarks/real_networks.py [--routes 5] [--min-length-m 400] [--seed 0]

Prints one table. Load time is `Town.load` (parse + arrays); rasters are the drivable-area
bitmap the layout rule reads and the static BEV planes of the `default` preset (both built
once per town and process; a city whose whole static grid would exceed 96 MB is drawn in
512 px tiles on demand, at most 48 held: the `held MB` column). DS/RC are means over the
routes at `regular` density, lb2.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from metrics.results import score_outcome
from metrics.rules import rule_set
from priboot.bev.config import preset
from priboot.bev.static import MAX_TILES, TILE_PX, TILED_ABOVE_BYTES, static_layers
from priboot.bev.static import _grid as static_grid
from priboot.map.town import Town
from priboot.report.table import format_table
from priboot.sim.agents import make_agent
from priboot.sim.routes import sample_routes
from priboot.sim.runner import drive_route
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
        config = preset("default")
        started = time.perf_counter()
        whole = static_layers(town, config, use_disk=False, tiled=False)
        whole_mb, whole_s = whole.memory_bytes / 1e6, time.perf_counter() - started
        del whole
        _, width, height = static_grid(town, config)
        groups = -(-len(set(config.static_kinds)) // 4)
        tiled = width * height * 4 * groups > TILED_ABOVE_BYTES
        held_mb = MAX_TILES * TILE_PX * TILE_PX * 4 * groups / 1e6 if tiled else whole_mb
        controls = Counter(j.type for j in town.junctions.values() if j.type not in ("internal", "dead_end"))
        scores = []
        for route in sample_routes(town, args.routes, args.min_length_m, args.seed, "regular"):
            result = drive_route(town, route, make_agent("autopilot"))
            scores.append(score_outcome(result.outcome, rule_set("lb2"), 1.0).score)
        ds = np.mean([s.driving_score for s in scores])
        rc = np.mean([s.route_completion_pct for s in scores])
        junctions = ", ".join(f"{kind} {n}" for kind, n in controls.most_common())
        rows.append([f"sumo:{name}", f"{town.total_road_length_m / 1000:.1f}", f"{xmax - xmin:.0f} x {ymax - ymin:.0f}",
                     junctions, f"{load_s:.2f}", f"{drivable_mb:.1f}", f"{whole_mb:.1f} ({whole_s:.1f} s)",
                     f"tiles, <= {held_mb:.0f}" if tiled else f"whole, {held_mb:.0f}",
                     f"{ds:.1f}", f"{rc:.1f}"])  # fmt: skip
        print(f"{name}: done", flush=True)
    headers = ["network", "road km", "extent m", "junctions by control", "load s", "drivable MB",
               "whole static BEV MB (build)", "held MB", f"autopilot DS ({args.routes} routes)", "RC"]  # fmt: skip
    print(format_table(headers, rows))


if __name__ == "__main__":
    main()
