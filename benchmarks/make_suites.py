"""Build the shipped benchmark suites (priboot/benchmark/suites/*.json): sample each
condition's routes with fixed seeds, drive them with SUMO's driver and store its figures.

    python benchmarks/make_suites.py [--suites small,standard,validation,scenarios] [--workers 2] [--refigure]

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

from logs.errors import PribootError
from priboot.benchmark.run import drive_conditions, figures
from priboot.benchmark.suite import SUITE_DIR, Condition, Suite, load_suite, save_suite
from priboot.map.town import Town
from priboot.scenarios import KINDS, SCENARIO_KINDS
from priboot.scenarios.placement import place_scenarios
from priboot.sim.routes import Route, sample_routes
from priboot.towns.generated import FAMILIES
from priboot.towns.sumo_networks import HELD_OUT

# 2: lb2's minimum speed as the leaderboard computes it (every vehicle around the ego, metrics.traffic_speed)
SUITE_VERSION = 2
# The scenarios suite's own: 3, eight kinds, and obstacles placed with room for the way back; 4,
# ParkingExit added
SCENARIOS_VERSION = 4
TRAINING_TOWNS = ("grid", "arterial", "spider")
SIZES = {  # routes per training town, unseen town, generated towns per family, per held-out network
    "small": (2, 3, 1, 1),
    "standard": (15, 20, 4, 10),
    "validation": (15, 20, 4, 10),
}
# (route seeds from, generated towns from): the validation suite has routes, traffic and generated
# towns of its own, apart from the standard suite's (the test) and from every seed training draws
# (logs 100-105, a round r of training seed s: s * 1000 + r, generated towns below 1000)
SEEDS = {"small": (7000, 1000), "standard": (7000, 1000), "validation": (9_100_000, 2000)}
SCENARIO_TOWNS = ("grid", "arterial", "spider", "random")
SCENARIO_ROUTES = (2, 1)  # per kind: routes on each built-in town, on each generated family's town
SCENARIO_ROUTE_M = 300.0
# kinds with a long stretch (the emergency vehicle's 180 m) need longer routes, and more tries to
# find the two lanes the same way they need
SCENARIO_ROUTE_M_FOR = {"YieldToEmergencyVehicle": 450.0}
SCENARIO_TRIES_FOR = {"YieldToEmergencyVehicle": 12}
# Each kind's routes are sampled from seeds by its place in this order (the order kinds were
# added), so that a new kind leaves the others' routes as they were
SEED_ORDER = (
    "Accident", "ConstructionObstacle", "DynamicObjectCrossing", "HardBreakRoute", "OppositeVehicleRunningRedLight",
    "OppositeVehicleTakingPriority", "StaticCutIn", "YieldToEmergencyVehicle", "ParkingExit",
)  # fmt: skip
WHAT = {
    "scenarios": "every scenario kind (a condition each) on the built-in towns and one generated town per "
    "family, one scenario a route, regular traffic",
    "small": "quick check (~5 min on 2 cores with the expert): 23 routes over every condition",
    "standard": "the full suite: 154 routes; training towns at regular and dense, an unseen built-in town, "
    "24 generated towns of 6 families, 2 held-out real networks",
    "validation": "the standard suite's five conditions on routes, traffic seeds and generated towns of its own "
    "(154 routes): rank levers and take ship decisions here, with --repetitions 2 (308 drives a driver); "
    "the standard suite is the test",
}


def _routes(town: str, count: int, seed: int, min_length_m: float = 400.0) -> list[Route]:
    return sample_routes(Town.load(town), count, min_length_m, seed, "regular")


def _scenario_routes(kind: str, town_name: str, count: int, seed: int) -> list[Route]:
    """`count` routes on the town, each with one scenario of `kind` (routes without room for it
    are passed over); fewer if the town has no room for it at all."""
    town = Town.load(town_name)
    found: list[Route] = []
    for attempt in range(SCENARIO_TRIES_FOR.get(kind, 5)):
        try:
            routes = sample_routes(town, 4 * count, SCENARIO_ROUTE_M_FOR.get(kind, SCENARIO_ROUTE_M),
                                   seed + 100 * attempt, "regular")  # fmt: skip
        except PribootError:
            return found
        for route in routes:
            try:
                (placed,) = place_scenarios(town, [route], [kind], seed + attempt)
            except PribootError:
                continue
            found.append(replace(placed, id=f"{kind}-{route.id}"))
            if len(found) == count:
                return found
    return found


def build_scenarios(workers: int, only: set[str] | None = None) -> Suite:
    """The scenarios suite; with `only`, just those kinds' conditions are built (and driven) again
    and the others kept from the shipped suite: each condition depends on its kind alone."""
    on_builtin, on_generated = SCENARIO_ROUTES
    kept = {c.name: c for c in load_suite("scenarios").conditions} if only else {}
    conditions, new = [], []
    for kind in (kind.name for kind in SCENARIO_KINDS):
        k = SEED_ORDER.index(kind)
        if only and kind not in only:
            conditions.append(kept[kind])
            continue
        routes = [
            r
            for t, town in enumerate(SCENARIO_TOWNS)
            for r in _scenario_routes(kind, town, on_builtin, 7300 + 10 * k + t)
        ]
        for f, family in enumerate(FAMILIES):
            routes += _scenario_routes(kind, f"gen:{family}:{1000 + k}", on_generated, 7400 + 10 * k + f)
        new.append(Condition(kind, f"{KINDS[kind].summary}: built-in towns and generated ones", tuple(routes)))
        conditions.append(new[-1])
    driven = with_autopilot(Suite("scenarios", SCENARIOS_VERSION, WHAT["scenarios"], tuple(new)), workers)
    figured = {c.name: c for c in driven.conditions}
    conditions = [figured.get(c.name, c) for c in conditions]
    return Suite("scenarios", SCENARIOS_VERSION, WHAT["scenarios"], tuple(conditions))


def build(name: str, workers: int, kinds: set[str] | None = None) -> Suite:
    if name == "scenarios":
        return build_scenarios(workers, kinds)
    per_town, unseen, per_family, per_network = SIZES[name]
    base, towns_from = SEEDS[name]
    train = [r for k, town in enumerate(TRAINING_TOWNS) for r in _routes(town, per_town, base + 1 + k)]
    generated = [r for k, family in enumerate(FAMILIES) for seed in range(towns_from, towns_from + per_family)
                 for r in _routes(f"gen:{family}:{seed}", 1, base + 100 + k, 300.0)]  # fmt: skip
    conditions = [
        Condition("train-towns-regular", f"unseen routes on the training towns ({', '.join(TRAINING_TOWNS)}), regular",
                  tuple(train)),
        Condition("train-towns-dense", "the same routes and traffic seeds at dense",
                  tuple(replace(r, density="dense") for r in train)),
        Condition("unseen-town-random", "the built-in town no training data came from",
                  tuple(_routes("random", unseen, base + 50))),
        Condition("generated-towns", f"{len(generated)} generated towns, seeds {towns_from}+, a route each",
                  tuple(generated)),
        Condition("held-out-real-networks", f"real networks kept out of training: {', '.join(HELD_OUT)}",
                  tuple(r for k, n in enumerate(HELD_OUT) for r in _routes(f"sumo:{n}", per_network, base + 200 + k))),
    ]  # fmt: skip
    return with_autopilot(Suite(name, SUITE_VERSION, WHAT[name], tuple(conditions)), workers)


def with_autopilot(suite: Suite, workers: int) -> Suite:
    """The suite with the autopilot's figures, driven now, stored in every condition."""
    driven = drive_conditions(suite.conditions, ("autopilot",), "", workers, progress=True)
    stored = tuple(replace(c, autopilot=figures(driven[(c.name, "autopilot")])) for c in suite.conditions)
    return replace(suite, conditions=stored)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suites", default="small,standard")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=SUITE_DIR)
    parser.add_argument("--refigure", action="store_true", help="keep the shipped routes, drive the autopilot again")
    parser.add_argument("--kinds", default="", help="scenarios suite: build only these kinds' conditions again")
    args = parser.parse_args()
    for name in args.suites.split(","):
        kinds = set(args.kinds.split(",")) if args.kinds else None
        suite = with_autopilot(load_suite(name), args.workers) if args.refigure else build(name, args.workers, kinds)
        save_suite(suite, args.out / f"{name}.json")
        print(f"wrote {args.out / f'{name}.json'}: {sum(len(c.routes) for c in suite.conditions)} routes")


if __name__ == "__main__":
    main()
