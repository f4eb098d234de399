"""lb2's minimum-speed rule against the leaderboard's, on recorded drives.

    python benchmarks/min_speed_check.py LOG_OR_DIR...

Replays each log through priboot's detector (metrics.traffic_speed, as `priboot score` does) and
through an independent transcription of CARLA Leaderboard 2.0's MinimumSpeedRouteTest
(metrics.leaderboard_reference: 1 m route waypoints, the furthest passed, the mean speed of every
background vehicle per tick), and prints, per log and overall, the checkpoints each calls events
and how far their percentages differ.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from logs.mcap_log import LogReader
from metrics.events import InfractionKind
from metrics.leaderboard_reference import leaderboard_min_speed_pcts
from metrics.monitor import RouteMonitor
from metrics.traffic_speed import background_speeds_mps
from priboot.map.log_town import route_edges, town_for_log
from priboot.map.route_path import build_route_path


def compare(path: Path, towns: dict) -> tuple[list[float], list[float]]:
    with LogReader(path) as reader:
        town = town_for_log(reader.metadata, path, towns)
        edges, start_m = route_edges(reader.metadata, path)
        route = build_route_path(town, edges, start_m)
        monitor = RouteMonitor(town, route, path.stem, edges)
        ego_xy, ego_speed, traffic = [], [], []
        for frame in reader.frames():
            monitor.update(frame)
            if monitor.ended:
                break
            ego_xy.append(np.array([frame.ego.x_m, frame.ego.y_m]))
            ego_speed.append(abs(frame.ego.speed_mps))
            traffic.append(background_speeds_mps(frame, "leaderboard"))
    ours = [e.percentage or 0.0 for e in monitor.finish().events if e.kind is InfractionKind.MIN_SPEED]
    waypoints = route.point_along(0.0, np.append(np.arange(0.0, route.length_m, 1.0), route.length_m))
    theirs = [p for p in leaderboard_min_speed_pcts(waypoints, ego_xy, ego_speed, traffic) if p < 100.0]
    return ours, theirs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", nargs="+", type=Path)
    args = parser.parse_args()
    paths = sorted(p for a in args.logs for p in ([a] if a.is_file() else a.rglob("*.mcap")))
    towns: dict = {}
    same_count, differences, events = 0, [], 0
    for path in paths:
        ours, theirs = compare(path, towns)
        events += len(theirs)
        if len(ours) == len(theirs):
            same_count += 1
            differences += [abs(a - b) for a, b in zip(ours, theirs, strict=True)]
        else:
            print(f"{path.name}: priboot {ours}, leaderboard {theirs}")
    worst, mean = max(differences, default=0.0), float(np.mean(differences)) if differences else 0.0
    print(f"{len(paths)} drives, {events} leaderboard events: the same number of events on {same_count}; "
          f"percentages differ by {mean:.2f} on average, {worst:.2f} at most")  # fmt: skip


if __name__ == "__main__":
    main()
