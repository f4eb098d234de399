"""Does the expert's spread rank the moments where it goes wrong? The AUROC of its spread for "an
infraction within the next 2 s", over every step of its drives of a suite.

The expert (a checkpoint with spread heads: `priboot spread-heads`) drives every route of the
suite (one process a worker, `--workers`); each step keeps its time and spread. A step is a
positive where an infraction of a moment (a collision with a vehicle, a pedestrian or the layout,
a red light, a stop sign, an emergency vehicle not yielded to: what fails a scenario) comes
within --horizon-s after it. The route-level events (the minimum speed's stretches, a timeout, a
blocked ego's 180 s) have no moment to foresee and are left out. Prints the AUROC of the speed spread, of the
path spread, and of their sum of ranks, with the share of positive steps, overall and per
condition; and writes the per-step figures to --out (.npz) for plots.

    python benchmarks/spread_auroc.py CKPT --suite validation [--workers 2] [--horizon-s 2] [--out steps.npz]
        [--overwrite]
"""

from __future__ import annotations

import argparse
import io
import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from logs.atomic import write_atomically
from logs.errors import PribootError
from priboot.report.table import format_table

HORIZON_S = 2.0
_TOWNS: dict = {}  # a worker's towns, loaded once


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """The probability that a positive step's score ranks above a negative's (ties count half)."""
    pos, neg = score[positive], score[~positive]
    if not len(pos) or not len(neg):
        return float("nan")
    _, inverse, counts = np.unique(np.concatenate([pos, neg]), return_inverse=True, return_counts=True)
    last = np.cumsum(counts)  # 1-based rank of each distinct value's last copy
    ranks = ((last - counts + 1 + last) / 2)[inverse]  # ties share their mean rank
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def _drive(job: tuple[str, str, dict]) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """One route: (condition, step times s, spreads (T, 2), infraction times s)."""
    import torch

    from priboot.benchmark.run import SCENARIO_FAILURES
    from priboot.expert.policy import ExpertAgent
    from priboot.map.town import cached_town
    from priboot.sim.routes import route_from_dict
    from priboot.sim.runner import drive_route

    torch.set_num_threads(1)
    condition, checkpoint, route_dict = job
    route = route_from_dict(route_dict)
    times, spreads = [], []

    class Recording(ExpertAgent):
        """The expert, keeping each step's time and spread as it acts."""

        def act(self, frame):  # noqa: ANN001, ANN202 - a Frame -> its SpeedSteer
            command = super().act(frame)
            times.append(frame.time_s)
            spreads.append(self.last[2].spread)
            return command

    result = drive_route(cached_town(_TOWNS, route.town), route, Recording(checkpoint))
    events = np.array(sorted(e.time_s for e in result.outcome.events if e.kind in SCENARIO_FAILURES), np.float64)
    return condition, np.array(times), np.array(spreads, np.float32).reshape(-1, 2), events


def positives(times_s: np.ndarray, events_s: np.ndarray, horizon_s: float) -> np.ndarray:
    """(T,) whether an infraction comes within horizon_s after each step (at or after it)."""
    if not len(events_s):
        return np.zeros(len(times_s), bool)
    nxt = np.searchsorted(events_s, times_s, side="left")
    has = nxt < len(events_s)
    out = np.zeros(len(times_s), bool)
    out[has] = events_s[nxt[has]] - times_s[has] <= horizon_s
    return out


def main() -> None:
    from priboot.benchmark.suite import load_suite
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.sim.routes import route_to_dict

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path, help="an expert checkpoint with spread heads")
    parser.add_argument("--suite", default="validation")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--horizon-s", type=float, default=HORIZON_S)
    parser.add_argument("--out", type=Path, default=None, help="per-step spreads and labels (.npz)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    args = parser.parse_args()
    if args.out is not None and args.out.exists() and not args.overwrite:
        raise SystemExit(f"error: --out {args.out} already exists; pass --overwrite to replace it")
    model, _, _ = load_checkpoint(args.checkpoint)
    if not model.config.spread_heads:
        raise SystemExit(f"error: {args.checkpoint} has no spread heads (priboot spread-heads fits them)")
    suite = load_suite(args.suite)
    jobs = [(c.name, str(args.checkpoint), route_to_dict(r)) for c in suite.conditions for r in c.routes]
    rows: dict[str, list] = {}
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        for condition, times, spreads, events in tqdm(pool.map(_drive, jobs), total=len(jobs), unit="route"):
            rows.setdefault(condition, []).append((spreads, positives(times, events, args.horizon_s)))
    table, everything = [], []
    for condition, drives in [*rows.items(), ("suite", [d for ds in rows.values() for d in ds])]:
        spread = np.concatenate([s for s, _ in drives])
        label = np.concatenate([p for _, p in drives])
        if condition != "suite":
            everything.append((spread, label))
        both = np.argsort(np.argsort(spread[:, 0])) + np.argsort(np.argsort(spread[:, 1]))
        table.append([condition, len(label), f"{100 * label.mean():.1f} %", f"{auroc(spread[:, 0], label):.3f}",
                      f"{auroc(spread[:, 1], label):.3f}", f"{auroc(both.astype(float), label):.3f}"])  # fmt: skip
    print(f"{args.checkpoint}, suite {args.suite}: AUROC of the spread for an infraction within {args.horizon_s:g} s")
    print(format_table(["condition", "steps", "positive", "speed spread", "path spread", "both (ranks)"], table))
    if args.out is not None:
        spread = np.concatenate([s for s, _ in everything])
        label = np.concatenate([p for _, p in everything])
        buffer = io.BytesIO()
        np.savez(buffer, spread=spread, positive=label)
        write_atomically(args.out, buffer.getvalue())  # whole, then renamed
        print(f"wrote {args.out}")


if __name__ == "__main__":
    try:
        main()
    except PribootError as exc:
        raise SystemExit(f"error: {exc}") from None
