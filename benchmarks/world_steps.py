"""World steps/s with the ego and Frame extraction, beside SUMO stepping alone, in one run.

    python benchmarks/world_steps.py [--town grid] [--density regular] [--steps 1000] [--rounds 3]

One route, one seed, so every run sees the same traffic. Each round measures, in turn:
- "SUMO alone": `libsumo.simulation.step()` with the ego driven by SUMO, the ego's
  subscriptions removed and nothing read back, the background population topped up as the
  world does (without the top-up the traffic drains away and SUMO alone looks faster);
- "world, external ego": `World.step(command)` + `World.frame()` with the bicycle-model ego
  placed by moveToXY (what the expert and the Gymnasium env use);
- "world, sumo ego": the same with SUMO's driver moving the ego (what the log recorder uses).
Rounds alternate so that machine-load drift hits all three alike; the ratios are the overhead.
"""

from __future__ import annotations

import argparse
import os
import time

import libsumo
from libsumo import constants as tc

from priboot.map.town import Town
from priboot.sim.routes import Route, sample_routes
from priboot.sim.vehicle import SpeedSteer
from priboot.sim.world import EGO_ID, EgoDriver, World


def steps_per_s(town: Town, route: Route, driver: EgoDriver, steps: int, read_frames: bool) -> tuple[float, float]:
    with World(town, route, driver) as world:
        command = SpeedSteer(6.0, 0.0) if driver is EgoDriver.EXTERNAL else None
        actors = 0
        t0 = time.perf_counter()
        if read_frames:
            for _ in range(steps):
                world.step(command)
                actors += len(world.frame().actors)
        else:
            libsumo.vehicle.unsubscribeContext(EGO_ID, tc.CMD_GET_VEHICLE_VARIABLE, world.config.frame_radius_m)
            libsumo.vehicle.unsubscribeContext(EGO_ID, tc.CMD_GET_PERSON_VARIABLE, world.config.frame_radius_m)
            for tls in world._tls_ids:
                libsumo.trafficlight.unsubscribe(tls)
            for i in range(steps):
                libsumo.simulation.step()
                if i % 10 == 9:
                    world._populate(initial=False)
        elapsed = time.perf_counter() - t0
    return steps / elapsed, actors / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--density", default="regular")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    town = Town.load(args.town)
    route = sample_routes(town, 1, min_length_m=1500.0, seed=11, density=args.density)[0]
    totals = {"sumo alone": 0.0, "world, external ego": 0.0, "world, sumo ego": 0.0}
    actors = 0.0
    for _ in range(args.rounds):
        totals["sumo alone"] += args.steps / steps_per_s(town, route, EgoDriver.SUMO, args.steps, False)[0]
        rate, actors = steps_per_s(town, route, EgoDriver.EXTERNAL, args.steps, True)
        totals["world, external ego"] += args.steps / rate
        totals["world, sumo ego"] += args.steps / steps_per_s(town, route, EgoDriver.SUMO, args.steps, True)[0]
    steps = args.steps * args.rounds
    base = steps / totals["sumo alone"]
    print(f"town {town.name}, density {args.density}, {steps} steps each, os.cpu_count() = {os.cpu_count()}")
    print(f"mean actors per frame (external ego): {actors:.1f}")
    print(f"{'mode':<22} {'steps/s':>9} {'overhead vs SUMO alone':>24}")
    for mode, seconds in totals.items():
        rate = steps / seconds
        print(f"{mode:<22} {rate:>9.0f} {base / rate:>23.2f}x")


if __name__ == "__main__":
    main()
