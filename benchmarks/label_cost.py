"""What one privileged label costs: the labeller's `label` call per frame, timed while it drives.

    python benchmarks/label_cost.py [--suite small] [--condition train-towns-dense] [--routes 6]

Drives the labeller (priboot.expert.labeller_agent) over the first `--routes` routes of a suite
condition in this process and times every `label` call (`--no-creep`, `--no-forecast`: without
those parts, to compare in one run) (junction foes, footprint forecasts,
the driver model rolled forward). Bootstrapping pays it once per labelled frame; the target is
<= 2 ms. Prints the median, 95th percentile, mean and max per condition.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from priboot.benchmark.suite import load_suite
from priboot.expert.labeller_agent import LabellerAgent
from priboot.expert.labels import DriverModelLabeller
from priboot.map.town import Town, cached_town
from priboot.sim.runner import drive_route


class TimedLabeller(LabellerAgent):
    def __init__(self, creep: bool, forecast_foes: bool) -> None:
        super().__init__()
        self.switches = {"creep": creep, "forecast_foes": forecast_foes, "forecast_traffic": forecast_foes,
                         "open_free_stops": creep}  # fmt: skip
        self.costs_s: list[float] = []

    def attach_world(self, world) -> None:  # noqa: ANN001 (the runner's World)
        assert self.town is not None and self.path is not None
        self.labeller = labeller = DriverModelLabeller(world, self.town, self.path, **self.switches)
        untimed = labeller.label

        def timed(frame):  # noqa: ANN001, ANN202
            started = time.perf_counter()
            out = untimed(frame)
            self.costs_s.append(time.perf_counter() - started)
            return out

        labeller.label = timed  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", default="small")
    parser.add_argument("--condition", action="append", default=None, help="condition name(s); default: all")
    parser.add_argument("--routes", type=int, default=6, help="routes per condition")
    parser.add_argument("--creep", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--forecast", action=argparse.BooleanOptionalAction, default=True,
                        help="footprint forecasts of junction foes and traffic (--no-forecast: the fixed yield "
                        "margin; with --no-creep, the labeller before issue 28 but for its bend speeds)")
    args = parser.parse_args()
    suite = load_suite(args.suite)
    towns: dict[str, Town] = {}
    print(f"{'condition':<26} {'labels':>7} {'median ms':>10} {'p95 ms':>8} {'mean ms':>8} {'max ms':>8}")
    for condition in suite.conditions:
        if args.condition and condition.name not in args.condition:
            continue
        agent = TimedLabeller(args.creep, args.forecast)
        for route in condition.routes[: args.routes]:
            drive_route(cached_town(towns, route.town), route, agent)
        ms = np.array(agent.costs_s) * 1000.0
        print(f"{condition.name:<26} {len(ms):>7} {np.median(ms):>10.3f} {np.percentile(ms, 95):>8.3f} "
              f"{ms.mean():>8.3f} {ms.max():>8.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
