"""Env steps per second with the camera and the expert: one UrbanDriveEnv in this process, then
UrbanDriveVectorEnv with N worlds in their own processes and the expert batched once a step.

Every env drives its own routes (regular traffic) with the expert's command as its action, so
episodes run as a trainer's would (they end and autoreset). Observations: the camera, depth and
the measurements (what a non-privileged learner sees); the expert sees its BEV. Prints env
steps/s in all and per core (os.cpu_count()), after a warm-up of --warmup steps. One env runs its
expert on one thread; the vector env's batch runs on every core (the worlds wait for it).

    python benchmarks/vector_env.py [--town grid] [--envs 2,4,8] [--steps 400] [--no-expert]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from priboot.env import UrbanDriveEnv
from priboot.report.table import format_table
from priboot.vector_env import UrbanDriveVectorEnv

OBSERVATIONS = ("camera", "depth", "measurements")


def single_env_steps_per_s(options: dict, steps: int, warmup: int) -> float:
    env = UrbanDriveEnv(**options)
    try:
        _, info = env.reset(seed=0)
        started, done = None, 0
        for t in range(warmup + steps):
            if t == warmup:
                started = time.perf_counter()
            action = info["expert"]["command"] if "expert" in info else np.array([8.0, 0.0], np.float32)
            _, _, terminated, truncated, info = env.step(action)
            done += t >= warmup
            if terminated or truncated:
                _, info = env.reset()
        return done / (time.perf_counter() - started)
    finally:
        env.close()


def vector_env_steps_per_s(n: int, options: dict, steps: int, warmup: int) -> float:
    envs = UrbanDriveVectorEnv(n, **options)
    try:
        _, infos = envs.reset(seed=0)
        started = None
        for t in range(warmup + steps):
            if t == warmup:
                started = time.perf_counter()
            actions = infos["expert"]["command"] if "expert" in infos else np.tile([8.0, 0.0], (n, 1))
            _, _, _, _, infos = envs.step(actions)
        return n * steps / (time.perf_counter() - started)
    finally:
        envs.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--envs", default="2,4,8", help="comma-separated numbers of worlds")
    parser.add_argument("--steps", type=int, default=400, help="timed vector steps (each N env steps)")
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--no-expert", action="store_true")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    torch.set_num_threads(1)  # one env: the expert on one thread, as in the benchmark's workers
    options = {"town": args.town, "observations": OBSERVATIONS, "expert": None if args.no_expert else "local"}
    rows = [["1 env, this process", "1", f"{single_env_steps_per_s(options, args.steps, args.warmup):.0f}"]]
    rows[0].append(f"{float(rows[0][2]) / 1:.0f} (one core)")
    torch.set_num_threads(cores)  # the vector env: its batch on every core while the worlds wait for it
    for n in (int(x) for x in args.envs.split(",")):
        rate = vector_env_steps_per_s(n, options, args.steps, args.warmup)
        rows.append([f"vector env, {n} worlds", str(n), f"{rate:.0f}", f"{rate / cores:.0f}"])
    expert = "no expert" if args.no_expert else "the shipped expert, batched"
    print(f"{args.town}, regular traffic; camera + depth + measurements; {expert}; {cores} cores")
    print(format_table(["run", "worlds", "env steps/s", "per core"], rows))


if __name__ == "__main__":
    main()
