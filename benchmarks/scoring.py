"""Scoring speed: Frames per second through the route monitor (every detector), one core.

    python benchmarks/scoring.py [--town grid] [--density regular] [--routes 3]

Records `--routes` closed-loop drives of the blind agent (which gives the detectors work:
collisions, lights, stop signs), then times (a) the monitor alone over decoded Frames and
(b) `score_log`, i.e. reading and decoding the log plus the monitor.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from logs.mcap_log import read_log
from metrics.monitor import RouteMonitor
from metrics.replay import score_log
from metrics.rules import rule_set
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.sim.agents import make_agent
from priboot.sim.recorder import record_drive
from priboot.sim.routes import sample_routes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--density", default="regular")
    parser.add_argument("--routes", type=int, default=3)
    args = parser.parse_args()
    town = Town.load(args.town)
    routes = sample_routes(town, args.routes, min_length_m=600.0, seed=21, density=args.density)
    rules = rule_set("lb2")
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for route in routes:
            path = Path(tmp) / f"{route.id}.mcap"
            record_drive(town, route, make_agent("blind"), path)
            paths.append(path)
        logs = [read_log(p) for p in paths]
        frames = sum(len(f) for _, f in logs)
        town.car_lane_index, town.drivable_area  # noqa: B018 - built once per town, not timed
        t0 = time.perf_counter()
        events = 0
        for meta, log_frames in logs:
            edges = meta.route["edges"]
            monitor = RouteMonitor(town, build_route_path(town, edges, meta.route["start_offset_m"]), "r", edges)
            for frame in log_frames:
                monitor.update(frame)
            events += len(monitor.finish().events)
        t1 = time.perf_counter()
        for path in paths:
            score_log(path, rules, 1.0, {town.source: town})
        t2 = time.perf_counter()
    print(f"town {town.name}, density {args.density}: {len(paths)} drives, {frames} frames, {events} events")
    print(f"monitor only:           {frames / (t1 - t0):8.0f} frames/s ({1e6 * (t1 - t0) / frames:.0f} us/frame)")
    print(f"score_log (read+score): {frames / (t2 - t1):8.0f} frames/s")


if __name__ == "__main__":
    main()
