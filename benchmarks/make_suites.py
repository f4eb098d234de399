"""Build the shipped benchmark suites (priboot/benchmark/suites/*.json): sample each
condition's routes with fixed seeds, drive them with SUMO's driver and store its figures.

    python benchmarks/make_suites.py [--suites small,standard] [--workers 2] [--refigure]

Run it only to change a suite, and bump SUITE_VERSION: results of different versions do not
compare. `--refigure` keeps each suite's routes as shipped and drives the autopilot again (a
change of how routes are scored, such as suite version 2's minimum-speed rule).

Route seeds (7000+) are not among the ones the README's training commands use
(100-105 for the logs, the trainer's rounds draw from the training seed), generated towns are
seeds 1000+ (training draws below 1000), and the real networks are the two held out.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from priboot.benchmark.run import drive_conditions, figures
from priboot.benchmark.suite import SUITE_DIR, Condition, Suite, load_suite, save_suite
from priboot.map.town import Town
from priboot.sim.routes import Route, sample_routes
from priboot.towns.generated import FAMILIES
from priboot.towns.sumo_networks import HELD_OUT

# 2: lb2's minimum speed as the leaderboard computes it (every vehicle around the ego, metrics.traffic_speed)
SUITE_VERSION = 2
TRAINING_TOWNS = ("grid", "arterial", "spider")
SIZES = {  # routes per training town, unseen town, generated towns per family, per held-out network
    "small": (2, 3, 1, 1),
    "standard": (15, 20, 4, 10),
}
WHAT = {
    "small": "quick check (~5 min on 2 cores with the expert): 23 routes over every condition",
    "standard": "the full suite: 154 routes; training towns at regular and dense, an unseen built-in town, "
    "24 generated towns of 6 families, 2 held-out real networks",
}


def _routes(town: str, count: int, seed: int, min_length_m: float = 400.0) -> list[Route]:
    return sample_routes(Town.load(town), count, min_length_m, seed, "regular")


def build(name: str, workers: int) -> Suite:
    per_town, unseen, per_family, per_network = SIZES[name]
    train = [r for k, town in enumerate(TRAINING_TOWNS) for r in _routes(town, per_town, 7001 + k)]
    generated = [r for k, family in enumerate(FAMILIES) for seed in range(1000, 1000 + per_family)
                 for r in _routes(f"gen:{family}:{seed}", 1, 7100 + k, 300.0)]  # fmt: skip
    conditions = [
        Condition("train-towns-regular", f"unseen routes on the training towns ({', '.join(TRAINING_TOWNS)}), regular",
                  tuple(train)),
        Condition("train-towns-dense", "the same routes and traffic seeds at dense",
                  tuple(replace(r, density="dense") for r in train)),
        Condition("unseen-town-random", "the built-in town no training data came from",
                  tuple(_routes("random", unseen, 7050))),
        Condition("generated-towns", f"{len(generated)} generated towns, seeds 1000+, a route each", tuple(generated)),
        Condition("held-out-real-networks", f"real networks kept out of training: {', '.join(HELD_OUT)}",
                  tuple(r for k, n in enumerate(HELD_OUT) for r in _routes(f"sumo:{n}", per_network, 7200 + k))),
    ]  # fmt: skip
    return with_autopilot(Suite(name, SUITE_VERSION, WHAT[name], tuple(conditions)), workers)


def with_autopilot(suite: Suite, workers: int) -> Suite:
    """The suite with the autopilot's figures, driven now, stored in every condition."""
    driven = drive_conditions(suite.conditions, ("autopilot",), "", workers, progress=True)
    stored = tuple(replace(c, autopilot=figures(driven[(c.name, "autopilot")])) for c in suite.conditions)
    return replace(suite, suite_version=SUITE_VERSION, conditions=stored)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suites", default="small,standard")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=SUITE_DIR)
    parser.add_argument("--refigure", action="store_true", help="keep the shipped routes, drive the autopilot again")
    args = parser.parse_args()
    for name in args.suites.split(","):
        suite = with_autopilot(load_suite(name), args.workers) if args.refigure else build(name, args.workers)
        save_suite(suite, args.out / f"{name}.json")
        print(f"wrote {args.out / f'{name}.json'}: {sum(len(c.routes) for c in suite.conditions)} routes")


if __name__ == "__main__":
    main()
