"""Closed-loop quality of the expert against SUMO's own driver, on routes it never saw.

    python benchmarks/expert_drive.py [--checkpoint C] [--routes 50] [--seed 2026] [--workers 2]

Samples `--routes` routes with a fixed seed over the towns the checkpoint was trained on (the
training routes were sampled with other seeds), drives each with the expert and with the
`autopilot` at `regular` and at `dense` (same routes, same traffic seeds), and the same on one
town that contributed no training data (`random` by default, regular density). Prints DS, RC,
IRS and infractions per km by kind (lb2), per agent and condition. Each worker process runs one
SUMO world at a time and torch on one thread.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context

from tqdm import tqdm

from metrics.events import InfractionKind
from metrics.results import score_outcome
from metrics.rules import rule_set

_towns: dict = {}
_agents: dict = {}


def _drive(job: tuple[str, str, str | None, dict, float | None, float | None]) -> dict:
    import torch

    from priboot.map.town import cached_town
    from priboot.sim.agents import make_agent
    from priboot.sim.routes import Route
    from priboot.sim.runner import drive_route

    torch.set_num_threads(1)
    condition, agent_name, checkpoint, route_dict, stop_below, lookahead_s = job
    route = Route(**{**route_dict, "edges": tuple(route_dict["edges"])})
    town = cached_town(_towns, route.town)
    agent = _agents.get(agent_name)
    if agent is None:
        agent = _agents[agent_name] = make_agent(agent_name, checkpoint)
        if agent_name == "expert" and stop_below is not None:
            agent.policy.stop_below_mps = stop_below
        if agent_name == "expert" and lookahead_s is not None:
            agent.policy.lookahead_s = lookahead_s
    result = drive_route(town, route, agent)
    scored = score_outcome(result.outcome, rule_set("lb2"), 1.0)
    return {
        "condition": condition, "agent": agent_name, "route": route.id, "ds": scored.score.driving_score,
        "rc": scored.score.route_completion_pct, "irs": scored.score.infraction_rate_score,
        "km": scored.score.km_driven, "kinds": Counter(e.kind.value for e in result.outcome.events),
    }  # fmt: skip


def main() -> None:
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.map.town import Town
    from priboot.report.table import format_table
    from priboot.sim.routes import route_to_dict, sample_routes

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--routes", type=int, default=50)
    parser.add_argument("--unseen-routes", type=int, default=20)
    parser.add_argument("--unseen-town", default="random")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the per-route rows here")
    parser.add_argument("--stop-below-mps", type=float, default=None, help="the expert's stop floor (default: its own)")
    parser.add_argument("--lookahead-s", type=float, default=None, help="the expert's pure-pursuit lookahead time")
    parser.add_argument("--expert-only", action="store_true", help="skip the autopilot")
    parser.add_argument("--conditions", default="regular,dense,unseen", help="which of regular, dense, unseen")
    args = parser.parse_args()
    _, _, record = load_checkpoint(args.checkpoint)
    trained = record.get("towns") or ["grid"]
    routes = []
    for k, name in enumerate(trained):
        count = args.routes // len(trained) + (1 if k < args.routes % len(trained) else 0)
        routes += sample_routes(Town.load(name), count, 400.0, args.seed + k, "regular")
    unseen = sample_routes(Town.load(args.unseen_town), args.unseen_routes, 400.0, args.seed, "regular")
    wanted = set(args.conditions.split(","))
    conditions = {
        name: rs
        for key, name, rs in (
            ("regular", "regular", routes),
            ("dense", "dense", [replace(r, density="dense") for r in routes]),
            ("unseen", f"unseen town {args.unseen_town}", unseen),
        )
        if key in wanted
    }
    agents = ("expert",) if args.expert_only else ("expert", "autopilot")
    jobs = [(c, agent, args.checkpoint, route_to_dict(r), args.stop_below_mps, args.lookahead_s)
            for c, rs in conditions.items() for r in rs for agent in agents]  # fmt: skip
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn")) as pool:
        for row in tqdm(pool.map(_drive, jobs), total=len(jobs), desc="driving", unit="route"):
            rows.append(row)
    kinds = [k.value for k in InfractionKind if k is not InfractionKind.OUTSIDE_ROUTE_LANES]
    table = []
    for condition in conditions:
        for agent in agents:
            sel = [r for r in rows if r["condition"] == condition and r["agent"] == agent]
            km = max(sum(r["km"] for r in sel), 1e-3)
            counts = sum((r["kinds"] for r in sel), Counter())
            per_km = ", ".join(f"{k.replace('_infractions', '').replace('collisions_', 'coll_')} {counts[k] / km:.2f}"
                               for k in kinds if counts[k]) or "-"  # fmt: skip
            ds, rc, irs = (sum(r[key] for r in sel) / len(sel) for key in ("ds", "rc", "irs"))
            table.append([condition, agent, len(sel), f"{ds:.1f}", f"{rc:.1f}", f"{irs:.1f}", f"{km:.1f}", per_km])
    print(f"checkpoint: {args.checkpoint or 'shipped'}, trained on {', '.join(trained)}; route seed {args.seed}")
    print(format_table(["condition", "agent", "routes", "DS", "RC", "IRS", "km", "infractions per km"], table))
    if args.json:
        with open(args.json, "w") as f:
            json.dump([{**r, "kinds": dict(r["kinds"])} for r in rows], f, indent=1)


if __name__ == "__main__":
    main()
