"""Repetitions: each route of a suite driven N times with other traffic seeds (the leaderboard's
`--repetitions`), and what they say about the noise.

Repetition 0 is the suite's own seed; repetition k >= 1 draws seed * 7919 + k * 104729 mod
(2^31 - 1). With N > 1 every drive's route id gets `_rep<k>` (the leaderboard's
`RouteScenario_N_repM`), so the results files and logs keep every repetition.

Measured on this project's suites, one route's DS moves by 17-21 points with its traffic seed
alone, so a lever is ranked by **paired** differences: two drivers on the same routes and seeds,
the difference taken drive by drive, its standard error sd(d) / sqrt(n).
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

from logs.errors import PribootError
from metrics.results import ScoredRoute
from priboot.benchmark.suite import Condition
from priboot.sim.routes import MAX_SEED

_REP = re.compile(r"_rep(\d+)$")


def repetition_seed(seed: int, k: int) -> int:
    """The traffic seed of repetition `k` of a route seeded `seed` (k = 0: its own)."""
    return seed if k == 0 else (seed * 7919 + k * 104729) % MAX_SEED


def check_repetitions(repetitions: int) -> int:
    if isinstance(repetitions, bool) or not isinstance(repetitions, int) or repetitions < 1:
        raise PribootError(f"--repetitions must be a whole number >= 1, got {repetitions!r}")
    return repetitions


def repeated(conditions: tuple[Condition, ...], repetitions: int) -> tuple[Condition, ...]:
    """The conditions with each route driven `repetitions` times (route by route); with more
    than one, the stored autopilot figures (of repetition 0 alone) are dropped."""
    if check_repetitions(repetitions) == 1:
        return conditions
    return tuple(
        replace(c, autopilot=None, routes=tuple(replace(r, id=f"{r.id}_rep{k}", seed=repetition_seed(r.seed, k))
                                                for r in c.routes for k in range(repetitions)))
        for c in conditions
    )  # fmt: skip


def base_route(route_id: str) -> tuple[str, int]:
    """(the suite's route id, the repetition) of a drive's route id."""
    match = _REP.search(route_id)
    return (route_id[: match.start()], int(match.group(1))) if match else (route_id, 0)


def _sd(values: list[float]) -> float:
    if len(values) < 2:
        return 0.0
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


def repetition_figures(scored: list[ScoredRoute]) -> dict[str, object]:
    """With several repetitions: each one's mean DS, their spread (sample sd) and the standard
    error of the condition's mean DS over every drive; {} for one repetition."""
    by_rep: dict[int, list[float]] = {}
    for s in scored:
        by_rep.setdefault(base_route(s.outcome.route_id)[1], []).append(s.score.driving_score)
    if len(by_rep) < 2:
        return {}
    means = [sum(v) / len(v) for _, v in sorted(by_rep.items())]
    every = [s.score.driving_score for s in scored]
    return {"repetitions": len(means), "ds_by_repetition": [round(m, 2) for m in means],
            "ds_spread": round(_sd(means), 2), "ds_se": round(_sd(every) / math.sqrt(len(every)), 2)}  # fmt: skip


def paired_diffs(a: list[ScoredRoute], b: list[ScoredRoute]) -> list[float]:
    """DS of `a` minus DS of `b`, drive by drive, on the drives both made of one condition (the
    same route id: the same route and seed; a route left out of either is left out)."""
    theirs = {s.outcome.route_id: s.score.driving_score for s in b}
    return [s.score.driving_score - theirs[s.outcome.route_id] for s in a if s.outcome.route_id in theirs]


def difference_figures(diffs: list[float]) -> dict[str, float] | None:
    """The mean of paired differences, its standard error and the number of pairs (None: none)."""
    if not diffs:
        return None
    return {"mean": round(sum(diffs) / len(diffs), 2), "se": round(_sd(diffs) / math.sqrt(len(diffs)), 2),
            "pairs": len(diffs)}  # fmt: skip
