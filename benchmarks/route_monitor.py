"""The route monitor's cost a Frame, per detector, on recorded drives (SUMO's time not counted).

    python benchmarks/route_monitor.py [--drives 2] [--rounds 2] [--out events.json]

Records --drives human-style drives in each of grid (dense), spider and arterial (dense: the
traffic, lights, stop signs and emergency vehicles that the detectors look at), then runs every
detector of a RouteMonitor over each drive's Frames. Times are CPU time of this thread
(`time.thread_time`), so that a machine shared with other work still gives a fair figure; the
last round's are printed. --out writes the events raised, to compare two commits' monitors
(they must be the same).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from logs.mcap_log import read_log
from metrics.monitor import RouteMonitor
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.report.table import format_table
from priboot.sim.recorder import profile_for, record_route
from priboot.sim.routes import sample_routes

TOWNS = (("grid", "dense", 5), ("spider", "regular", 7), ("arterial", "dense", 9))


def recorded_drives(per_town: int) -> list[tuple[Town, object, list]]:
    drives = []
    for name, density, seed in TOWNS:
        town = Town.load(name)
        for route in sample_routes(town, per_town, min_length_m=600.0, seed=seed, density=density):
            with tempfile.TemporaryDirectory() as tmp:
                log = record_route(town, route, profile_for(seed, 0), Path(tmp) / "drive.mcap")
                _, frames = read_log(log.path)
            drives.append((town, route, frames))
    return drives


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--drives", type=int, default=2, help="drives per town (default 2)")
    parser.add_argument("--rounds", type=int, default=2, help="passes over the drives; the last is timed")
    parser.add_argument("--out", type=Path, help="write the events raised here (JSON)")
    args = parser.parse_args()
    drives = recorded_drives(args.drives)
    per_s: dict[str, float] = {}
    events: list[list[dict]] = []
    frames_seen = 0
    for _ in range(args.rounds):
        per_s, events, frames_seen = {}, [], 0
        for town, route, frames in drives:
            path = build_route_path(town, route.edges, route.start_offset_m)
            monitor = RouteMonitor(town, path, route.id, route.edges)
            raised = []
            for i, frame in enumerate(frames):
                previous = frames[i - 1] if i else None
                for detector in monitor._detectors:
                    started = time.thread_time()
                    raised += detector.update(frame, previous)
                    name = type(detector).__name__
                    per_s[name] = per_s.get(name, 0.0) + time.thread_time() - started
            frames_seen += len(frames)
            events.append([e.to_dict() for e in raised])
    total = sum(per_s.values())
    rows = [[name, f"{1e6 * s / frames_seen:.1f}"] for name, s in sorted(per_s.items(), key=lambda kv: -kv[1])]
    print(format_table(["detector", "CPU us / Frame"], [*rows, ["all", f"{1e6 * total / frames_seen:.1f}"]]))
    print(f"{len(drives)} drives, {frames_seen} Frames, {sum(map(len, events))} events")
    if args.out:
        args.out.write_text(json.dumps(events, sort_keys=True, default=str))


if __name__ == "__main__":
    main()
