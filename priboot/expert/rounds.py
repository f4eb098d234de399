"""Bootstrapping rounds (DAgger): drive, label with the driver model, aggregate, retrain."""

from __future__ import annotations

from collections import Counter

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from metrics.results import score_outcome
from metrics.rules import rule_set
from priboot.bev.config import BevConfig
from priboot.expert.bootstrap import moment_shares, rollout
from priboot.expert.fit import FitRun, History, fit
from priboot.expert.model import ExpertNet
from priboot.expert.policy import ExpertAgent, ExpertPolicy
from priboot.expert.resume import Progress, TrainingState, history_dict, random_states
from priboot.expert.samples import Samples
from priboot.expert.train_args import TrainArgs
from priboot.map.town import Town
from priboot.scenarios.placement import parse_kinds, place_scenarios
from priboot.sim.routes import Route, sample_routes

ROUND_ROUTE_LENGTH_M = 400.0



def round_route_counts(n_towns: int, routes: int, round_number: int) -> list[int]:
    """Routes per town in round `round_number` (1-based): an even share, and the towns that get
    one more move on each round, so with more towns than routes every town is driven in turn."""
    extra = routes % n_towns
    start = (round_number - 1) * extra
    return [routes // n_towns + (1 if (k - start) % n_towns < extra else 0) for k in range(n_towns)]


def round_routes(towns: list[Town], args: TrainArgs, round_number: int) -> list[tuple[Town, Route]]:
    """The routes the expert drives in round `round_number`, shared out over the towns, with
    `args.round_scenarios` placed on them where they have room (the teacher then labels how
    each kind of trouble is met)."""
    routes = []
    kinds = parse_kinds(args.round_scenarios) if args.round_scenarios else []
    for town, count in zip(towns, round_route_counts(len(towns), args.round_routes, round_number), strict=True):
        if count:
            seed = args.seed * 1000 + round_number
            sampled = sample_routes(town, count, ROUND_ROUTE_LENGTH_M, seed, args.round_density)
            if kinds:
                sampled = place_scenarios(town, sampled, kinds, seed, require_every_kind=False)
            routes += [(town, route) for route in sampled]
    return routes


def bootstrap_rounds(
    model: ExpertNet,
    bev: BevConfig,
    train_samples: Samples,
    val_loader: DataLoader,
    town_sources: list[str],
    args: TrainArgs,
    history: History,
    generator: torch.Generator,
    state: TrainingState,
    progress: Progress | None = None,
) -> Samples:
    """Run args.rounds rounds on the towns the logs came from; returns the training set with every
    round's samples added. Each round's samples are saved as soon as it has driven, and rounds
    that `progress` (a resumed run) has finished are not driven or fitted again."""

    towns = {source: Town.load(source) for source in town_sources}
    rules = rule_set("lb2")
    for r in range(1, args.rounds + 1):
        finished = progress is not None and (r < progress.phase or (r == progress.phase and progress.phase_done))
        saved = state.load_round(r) if progress is not None and r <= progress.phase else None
        if saved is not None:
            train_samples = Samples.concat([train_samples, saved])
            if finished:
                continue
            start = progress.fit if progress is not None and r == progress.phase else None
            fit(model, train_samples, val_loader, bev, args, args.round_epochs, args.lr * 0.5, history, generator,
                f"round {r}", FitRun(state, r, start))  # fmt: skip
            continue
        model.eval()
        policy = ExpertPolicy(model, bev)
        policy.stop_below_mps = args.round_stop_below_mps
        agent = ExpertAgent(policy=policy)
        parts, scores, kinds, moments = [], [], Counter(), []
        routes = round_routes(list(towns.values()), args, r)
        for town, route in tqdm(routes, desc=f"round {r}: expert drives", unit="route"):
            result = rollout(town, route, agent, every=args.sample.every, moment_weight=args.moment_weight)
            parts.append(result.samples)
            moments += result.moments
            scored = score_outcome(result.outcome, rules, 1.0)
            scores.append((scored.score.driving_score, scored.score.route_completion_pct,
                           scored.score.infraction_rate_score))  # fmt: skip
            kinds.update(e.kind.value for e in result.outcome.events)
        new = Samples.concat(parts)
        ds, rc, irs = (float(np.mean([s[i] for s in scores])) for i in range(3))
        met = Counter(spec.kind for _, route in routes for spec in route.scenarios)
        shares = moment_shares(moments, new.weight)
        report = {"round": r, "routes": len(routes), "ds": ds, "rc": rc, "irs": irs, "infractions": dict(kinds),
                  "new_samples": len(new), "scenarios": dict(met), "moments": shares}  # fmt: skip
        history.rounds.append(report)
        tqdm.write(
            f"round {r}: the expert drove {len(routes)} routes ({sum(met.values())} scenarios): DS {ds:.1f}, "
            f"RC {rc:.1f}, IRS {irs:.1f}, infractions {dict(kinds) or 'none'}; {len(new)} labelled samples join "
            "the training set; share of samples / of the loss's weight: "
            + ", ".join(f"{k} {v['samples']:.1%} / {v['weight']:.1%}" for k, v in shares.items())
        )
        train_samples = Samples.concat([train_samples, new])
        history.markers.append((len(history.train), f"round {r}"))
        state.save_round(r, new)
        state.save(Progress(r, False, model.state_dict(), history_dict(history), random_states(generator)))
        fit(model, train_samples, val_loader, bev, args, args.round_epochs, args.lr * 0.5, history, generator,
            f"round {r}", FitRun(state, r))  # fmt: skip
    return train_samples
