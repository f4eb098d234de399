"""Where the labeller loses against the autopilot: the worst routes, their first events, pictures.

    priboot benchmark --agent labeller,autopilot --suite validation --out RUN --report
    python benchmarks/labeller_gap.py RUN [--worst 20] [--pictures DIR] [--json FILE]

Re-scores both agents' logs of RUN (lb2), pairs them by route and repetition, and ranks the
routes by the autopilot's Driving Score minus the labeller's. For each of the --worst routes it
prints both drives' events and the moment the gap opens: the labeller's first penalised event
(or, with none, the first time it falls 20 m behind the autopilot's progress). --pictures writes,
for each, the two BEVs side by side (labeller left, autopilot right, where it was at the same
point of the route) 3 s before, at and 2 s after that moment (the colours: `priboot bev
render`). A count of the causes (the first event's kind) is printed at the end.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from logs.errors import PribootError
from logs.mcap_log import LogReader
from metrics.replay import score_log
from metrics.results import ScoredRoute
from metrics.rules import rule_set
from metrics.scores import DEFAULT_IRS_LAMBDA
from priboot.bev import preset
from priboot.bev.video import drive_for_log
from priboot.bev.visual import composite
from priboot.map.town import Town
from priboot.report.png import write_png
from priboot.report.table import format_table

BEHIND_M = 20.0  # the labeller this far behind the autopilot's progress: the gap has opened
SHOT_OFFSETS_S = (-3.0, 0.0, 2.0)


def paired_logs(run: Path) -> list[tuple[str, Path, Path]]:
    """(condition/route, labeller's log, autopilot's log) for every route both drove."""
    pairs = []
    for log in sorted((run / "labeller" / "logs").glob("*/*.mcap")):
        other = run / "autopilot" / "logs" / log.parent.name / log.name
        if other.is_file():
            pairs.append((f"{log.parent.name}/{log.stem}", log, other))
    if not pairs:
        raise PribootError(f"{run}: no routes driven by both labeller and autopilot (run the benchmark with "
                           "--agent labeller,autopilot --report)")  # fmt: skip
    return pairs


def _progress_m(log: Path) -> tuple[np.ndarray, np.ndarray]:
    """(time_s, distance along the route in m) of every frame of a log."""
    with LogReader(log) as reader:
        rows = [(f.time_s, f.route.distance_along_m) for f in reader]
    data = np.array(rows) if rows else np.zeros((0, 2))
    return data[:, 0], data[:, 1]


def gap_moment_s(labeller: ScoredRoute, autopilot: ScoredRoute, l_log: Path, a_log: Path) -> tuple[float, str]:
    """When and how the gap opens: the labeller's first penalised event that the autopilot's drive
    has no event of the same kind for, else the first time it is BEHIND_M behind."""
    theirs = Counter(e.kind for e in autopilot.outcome.events)
    for event in sorted(labeller.outcome.events, key=lambda e: e.time_s):
        if theirs[event.kind] > 0:
            theirs[event.kind] -= 1
            continue
        return event.time_s, event.kind.value
    lt, lp = _progress_m(l_log)
    at, ap = _progress_m(a_log)
    if len(lt) and len(at):
        behind = np.interp(lt, at, ap) - lp > BEHIND_M
        if behind.any():
            return float(lt[np.argmax(behind)]), f"behind by {BEHIND_M:.0f} m"
    return float(lt[-1]) if len(lt) else 0.0, "no event"


def _views(log: Path, at: list[float], by: str, towns: dict[str, Town]) -> list[tuple[np.ndarray, float]]:
    """The default BEV (no legend, 2x) of a log's first frame at or past each value of `at`, by
    "time" (s) or "progress" (m along the route), with that frame's progress; the last frame's
    where the drive ended first."""
    config = preset("default")
    shots: dict[int, tuple[np.ndarray, float]] = {}
    with LogReader(log) as reader:
        drive, last = drive_for_log(reader, config, towns), None
        for frame in reader:
            drive.observe(frame)
            last = frame
            value = frame.time_s if by == "time" else frame.route.distance_along_m
            for i, target in enumerate(at):
                if i not in shots and value >= target - 1e-6:
                    shots[i] = (_picture(drive.render(frame), config), frame.route.distance_along_m)
            if len(shots) == len(at):
                break
        if last is None:
            raise PribootError(f"log {log} has no frames")
        for i in range(len(at)):
            shots.setdefault(i, (_picture(drive.render(last), config), last.route.distance_along_m))
    return [shots[i] for i in range(len(at))]


def _picture(raster: np.ndarray, config) -> np.ndarray:
    h, w = config.size_px
    return cv2.resize(composite(raster, config), (2 * w, 2 * h), interpolation=cv2.INTER_NEAREST)


def side_by_side(l_log: Path, a_log: Path, times_s: list[float], towns: dict[str, Town]) -> list[np.ndarray]:
    """At each time: the labeller's BEV (left) and the autopilot's (right) where it was at the same
    point of the route, so that both show the same place."""
    left = _views(l_log, times_s, "time", towns)
    right = _views(a_log, [progress for _, progress in left], "progress", towns)
    gap = np.full((left[0][0].shape[0], 8, 3), 255, np.uint8)
    return [np.hstack([lp, gap, rp]) for (lp, _), (rp, _) in zip(left, right, strict=True)]


def _kinds(scored: ScoredRoute) -> str:
    return ", ".join(f"{k.value} {n}" for k, n in Counter(e.kind for e in scored.outcome.events).items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a benchmark --out with labeller and autopilot logs (--report)")
    parser.add_argument("--worst", type=int, default=20)
    parser.add_argument("--pictures", type=Path, help="directory for side-by-side BEV pictures (created)")
    parser.add_argument("--json", type=Path, help="write every pair's figures here")
    args = parser.parse_args()
    rules, towns = rule_set("lb2"), {}
    rows = []
    for name, l_log, a_log in paired_logs(args.run):
        ls, as_ = (score_log(p, rules, DEFAULT_IRS_LAMBDA, towns) for p in (l_log, a_log))
        rows.append((as_.score.driving_score - ls.score.driving_score, name, l_log, a_log, ls, as_))
    rows.sort(key=lambda r: -r[0])
    table, causes = [], Counter()
    records = [{"route": name, "gap": gap, "labeller_ds": ls.score.driving_score,
                "autopilot_ds": as_.score.driving_score, "labeller_events": _kinds(ls),
                "autopilot_events": _kinds(as_)} for gap, name, _, _, ls, as_ in rows]  # fmt: skip
    for (gap, name, l_log, a_log, ls, as_), record in zip(rows[: args.worst], records, strict=False):
        at_s, cause = gap_moment_s(ls, as_, l_log, a_log)
        causes[cause] += 1
        table.append([name, f"{ls.score.driving_score:.1f}", f"{as_.score.driving_score:.1f}", f"{gap:.1f}",
                      f"{at_s:.1f}", cause, record["labeller_events"], record["autopilot_events"]])  # fmt: skip
        if args.pictures is not None:
            args.pictures.mkdir(parents=True, exist_ok=True)
            shots = side_by_side(l_log, a_log, [at_s + o for o in SHOT_OFFSETS_S], towns)
            for offset, picture in zip(SHOT_OFFSETS_S, shots, strict=True):
                write_png(args.pictures / f"{name.replace('/', '_')}_{offset:+.0f}s.png", picture)
    print(format_table(["route", "labeller DS", "autopilot DS", "gap", "at s", "the gap opens with",
                        "labeller's events", "autopilot's events"], table))  # fmt: skip
    mean = float(np.mean([r[0] for r in rows]))
    print(f"{len(rows)} paired routes; the autopilot leads by {mean:.2f} DS on average")
    print("causes among the worst:", ", ".join(f"{k} {n}" for k, n in causes.most_common()))
    if args.json is not None:
        args.json.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
