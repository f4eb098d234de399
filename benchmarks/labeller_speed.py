"""Where the labeller is slower than the autopilot: on free road, in bends and on straights.

    priboot benchmark --agent labeller,autopilot --suite validation --out RUN --report
    python benchmarks/labeller_speed.py RUN

Reads both agents' logs of RUN, pairs them by route, and cuts each route into 2 m bins of
progress. A bin counts where both drives moved through it (> 0.5 m/s) with no vehicle within
FREE_AHEAD_M ahead in the ego's lane (free road: what the ego chose, not what a leader made
it do). A bin is a bend where the labeller's bend limit (`curve_speed_limits`) lies under the
speed limit. Prints, for bends and straights, the labeller's mean speed minus the autopilot's
and each one's speed as a share of the limit; then both drivers' lateral acceleration while
turning, their share of time standing, and their launch time from standstill to 5 m/s.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from logs.frame import ActorClass
from logs.mcap_log import LogReader
from priboot.expert.labels import curve_speed_limits
from priboot.map.log_town import route_path_for_log, town_for_log
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.report.table import format_table

sys.path.insert(0, str(Path(__file__).parent))
from labeller_gap import paired_logs  # noqa: E402

BIN_M = 2.0
FREE_AHEAD_M = 30.0
LANE_HALF_WIDTH_M = 2.0
MOVING_MPS = 0.5
TURNING_RADPS = 0.15
STANDING_MPS = 0.2
LAUNCH_TO_MPS = 5.0


def read_drive(log: Path, towns: dict[str, Town]) -> tuple[RoutePath, np.ndarray]:
    """The log's route and, per frame, (progress m, speed m/s, free distance ahead m, yaw rate rad/s)."""
    rows = []
    with LogReader(log) as reader:
        town = town_for_log(reader.metadata, reader.path, towns)
        path = route_path_for_log(town, reader.metadata, reader.path)
        for f in reader:
            ahead = np.inf
            actors = f.actors
            if len(actors):
                d = actors.pose[:, :2] - (f.ego.x_m, f.ego.y_m)
                c, s = np.cos(f.ego.yaw_rad), np.sin(f.ego.yaw_rad)
                along, across = d @ (c, s), d @ (-s, c)
                vehicle = actors.actor_class != ActorClass.PEDESTRIAN
                lane = (along > 0) & (np.abs(across) < LANE_HALF_WIDTH_M) & vehicle
                if lane.any():
                    ahead = float(along[lane].min())
            rows.append((f.route.distance_along_m, f.ego.speed_mps, ahead, f.ego.yaw_rate_radps))
    return path, np.array(rows).reshape(-1, 4)


def binned_free_speed(drive: np.ndarray, edges_m: np.ndarray) -> np.ndarray:
    """Mean speed of the free, moving frames in each bin (NaN where none)."""
    index = np.digitize(drive[:, 0], edges_m) - 1
    keep = (drive[:, 1] > MOVING_MPS) & (drive[:, 2] > FREE_AHEAD_M) & (index >= 0) & (index < len(edges_m) - 1)
    total = np.bincount(index[keep], drive[keep, 1], len(edges_m) - 1)
    count = np.bincount(index[keep], None, len(edges_m) - 1)
    with np.errstate(invalid="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def launch_times_s(speed_mps: np.ndarray, step_s: float) -> list[float]:
    """Seconds from each start from standstill to LAUNCH_TO_MPS (within 10 s)."""
    out, i = [], 1
    while i < len(speed_mps):
        if speed_mps[i - 1] < 0.1 <= speed_mps[i]:
            j = i
            while j < min(len(speed_mps), i + int(10 / step_s)) and speed_mps[j] < LAUNCH_TO_MPS:
                j += 1
            if j < len(speed_mps) and speed_mps[j] >= LAUNCH_TO_MPS:
                out.append((j - i) * step_s)
            i = j
        i += 1
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a benchmark --out with labeller and autopilot logs (--report)")
    args = parser.parse_args()
    towns: dict[str, Town] = {}
    diff = {"bend": [], "straight": []}
    share = {(who, kind): [] for who in ("labeller", "autopilot") for kind in diff}
    lateral, standing, launches = {"labeller": [], "autopilot": []}, {"labeller": [], "autopilot": []}, {
        "labeller": [], "autopilot": []}  # fmt: skip
    for _, l_log, a_log in paired_logs(args.run):
        path, lab = read_drive(l_log, towns)
        _, auto = read_drive(a_log, towns)
        for who, drive in (("labeller", lab), ("autopilot", auto)):
            turning = np.abs(drive[:, 3]) > TURNING_RADPS
            lateral[who] += list(np.abs(drive[turning, 1] * drive[turning, 3]))
            standing[who].append(float((drive[:, 1] < STANDING_MPS).mean()))
            launches[who] += launch_times_s(drive[:, 1], 0.1)
        end_m = min(lab[-1, 0], auto[-1, 0]) if len(lab) and len(auto) else 0.0
        edges = np.arange(5.0, end_m - 5.0, BIN_M)
        if len(edges) < 3:
            continue
        centres = 0.5 * (edges[:-1] + edges[1:])
        ls, au = binned_free_speed(lab, edges), binned_free_speed(auto, edges)
        limit = np.array([path.speed_limit_at(float(c)) for c in centres])
        bend_limit = np.interp(centres, path.vertex_progress_m, np.minimum(curve_speed_limits(path), 99.0))
        both = ~np.isnan(ls) & ~np.isnan(au)
        for kind, where in (("bend", bend_limit < limit - 0.5), ("straight", bend_limit >= limit - 0.5)):
            sel = both & where
            diff[kind] += list(ls[sel] - au[sel])
            share["labeller", kind] += list(ls[sel] / limit[sel])
            share["autopilot", kind] += list(au[sel] / limit[sel])
    rows = [[kind, len(diff[kind]), f"{np.mean(diff[kind]):+.2f}", f"{np.mean(share['labeller', kind]):.3f}",
             f"{np.mean(share['autopilot', kind]):.3f}"] for kind in diff]  # fmt: skip
    print(format_table(["free road", "2 m bins", "labeller - autopilot m/s", "labeller / limit",
                        "autopilot / limit"], rows))  # fmt: skip
    rows = [[who, f"{np.median(lateral[who]):.2f}", f"{np.percentile(lateral[who], 90):.2f}",
             f"{np.percentile(lateral[who], 99):.2f}", f"{np.mean(standing[who]):.3f}",
             f"{np.median(launches[who]):.1f} ({len(launches[who])})"] for who in lateral]  # fmt: skip
    print(format_table(["driver", "lateral m/s2 turning: median", "p90", "p99", "time standing",
                        "launch to 5 m/s, median s (n)"], rows))  # fmt: skip


if __name__ == "__main__":
    main()
