"""Route scores from typed events: route completion, Driving Score, Infraction Rate Score.

- RC: the share of the route driven, 0-100 (100 once the route counts as completed).
- DS = RC x penalty (metrics.rules), 0-100, as the leaderboard's `score_composed`.
- IRS (PRIBOOT) = RC x prod_i exp(-lambda x (n_i / L) x (1 - p_i)) over counted infraction
  kinds i, with n_i events of factor p_i over L km driven (L = route length x RC, as the
  leaderboard counts km for its per-km rates, floored at 1 m). The same infraction *rate* gives
  the same IRS on a 5 km and a 10 km route, where DS keeps falling with the count. With
  lambda = 1.0 (the default), one infraction per km of factor p costs a factor exp(-(1 - p)).
  The outside-route-lanes and minimum-speed terms are shares of distance or speed, already
  independent of route length: they enter IRS as the same factors as in DS.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from metrics.events import Infraction, InfractionKind
from metrics.rules import RuleSet

DEFAULT_IRS_LAMBDA = 1.0
MIN_KM = 0.001  # the leaderboard's floor for per-km rates


@dataclass(frozen=True)
class RouteScore:
    rules: str
    irs_lambda: float
    route_completion_pct: float
    penalty: float  # in [0, 1]
    driving_score: float  # RC x penalty, 0-100
    infraction_rate_score: float  # 0-100
    km_driven: float
    infractions_per_km: dict[str, float]  # counted kinds (and route-ending ones) per km driven


def km_driven(route_length_m: float, completion_pct: float) -> float:
    return route_length_m / 1000.0 * completion_pct / 100.0


def _outside_share(events: Sequence[Infraction]) -> float:
    pct = sum(e.percentage or 0.0 for e in events if e.kind is InfractionKind.OUTSIDE_ROUTE_LANES)
    return min(1.0, max(0.0, pct / 100.0))


def _min_speed_costs(events: Sequence[Infraction], weight: float) -> list[float]:
    return [
        weight * (1.0 - min(100.0, e.percentage or 0.0) / 100.0) for e in events if e.kind is InfractionKind.MIN_SPEED
    ]


def scored_events(events: Sequence[Infraction], rules: RuleSet) -> list[Infraction]:
    return [e for e in events if e.kind in rules.scored]


def counted_kinds(events: Sequence[Infraction], rules: RuleSet) -> Counter[InfractionKind]:
    """How many events of each kind that has a fixed factor."""
    return Counter(e.kind for e in scored_events(events, rules) if e.kind in rules.factors)


def _share_factor(events: Sequence[Infraction], rules: RuleSet) -> float:
    """The product-form factor of the terms that are shares, not counts: outside lanes, minimum speed."""
    value = 1.0 - _outside_share(events)
    for cost in _min_speed_costs(events, rules.min_speed_weight):
        value *= 1.0 - cost
    return value


def penalty(events: Sequence[Infraction], rules: RuleSet) -> float:
    events = scored_events(events, rules)
    counts = counted_kinds(events, rules)
    if rules.combine == "sum":
        total = sum(rules.values[k] * n for k, n in counts.items()) + sum(
            _min_speed_costs(events, rules.min_speed_weight)
        )
        return (1.0 - _outside_share(events)) / (1.0 + total)
    value = _share_factor(events, rules)
    for kind, n in counts.items():
        value *= rules.factors[kind] ** n
    return value


def infraction_rate_score(
    completion_pct: float,
    route_length_m: float,
    events: Sequence[Infraction],
    rules: RuleSet,
    irs_lambda: float = DEFAULT_IRS_LAMBDA,
) -> float:
    events = scored_events(events, rules)
    km = max(km_driven(route_length_m, completion_pct), MIN_KM)
    exponent = sum(n / km * (1.0 - rules.factors[k]) for k, n in counted_kinds(events, rules).items())
    return completion_pct * math.exp(-irs_lambda * exponent) * _share_factor(events, rules)


def score_route(
    completion_pct: float,
    route_length_m: float,
    events: Sequence[Infraction],
    rules: RuleSet,
    irs_lambda: float = DEFAULT_IRS_LAMBDA,
) -> RouteScore:
    km = km_driven(route_length_m, completion_pct)
    scored = scored_events(events, rules)
    rate_kinds = [k for k in InfractionKind if k in rules.scored and k is not InfractionKind.OUTSIDE_ROUTE_LANES]
    per_km = {k.value: sum(e.kind is k for e in scored) / max(km, MIN_KM) for k in rate_kinds}
    p = penalty(events, rules)
    return RouteScore(
        rules=rules.name,
        irs_lambda=irs_lambda,
        route_completion_pct=completion_pct,
        penalty=p,
        driving_score=max(0.0, completion_pct * p),
        infraction_rate_score=infraction_rate_score(completion_pct, route_length_m, events, rules, irs_lambda),
        km_driven=km,
        infractions_per_km=per_km,
    )
