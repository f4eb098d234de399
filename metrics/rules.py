"""Scoring rule sets, versioned: how infractions turn into a penalty. One source of truth for
every factor.

- `lb2` (default), CARLA Leaderboard 2.0: penalty = product over events of a fixed factor
  (pedestrian 0.50, vehicle 0.60, layout 0.65, red light 0.70, stop 0.80, scenario timeout
  0.70, yield to emergency vehicle 0.70), times (1 - outside-route-lanes % / 100), times
  1 - 0.3 x (1 - pct / 100) per minimum-speed event.
- `lb1`, Leaderboard 1.0: the five original factors and the outside-route-lanes term; it had
  no minimum-speed, emergency-vehicle or scenario-timeout infractions, so they are not scored
  (they are still detected and kept in the event list, marked unscored).
- `lb21`, the Leaderboard 2.1 branch: penalty = (1 - outside % / 100) / (1 + sum of values),
  values pedestrian 1.0, vehicle 0.7, layout 0.6, red light 0.4, stop 0.25, scenario timeout
  0.4, emergency vehicle 0.4, and 0.4 x (1 - pct / 100) per minimum-speed event.
- `bench2drive`: Leaderboard 2.0 without the minimum-speed term.
- `lb2-flow`: lb2 with priboot's earlier minimum-speed reference, the vehicles heading within
  45 deg of the ego rather than all of them (metrics.traffic_speed); it is chosen before the
  drive is monitored, so it applies to `drive` and `score`, where the rule set is known then.

Route deviation, blocked and route timeout end the route in every rule set and carry no factor.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from logs.errors import PribootError
from metrics.context import MIN_SPEED_REFERENCES
from metrics.events import InfractionKind as K

LB2_FACTORS: Mapping[K, float] = MappingProxyType(
    {
        K.COLLISION_PEDESTRIAN: 0.50,
        K.COLLISION_VEHICLE: 0.60,
        K.COLLISION_LAYOUT: 0.65,
        K.RED_LIGHT: 0.70,
        K.STOP_SIGN: 0.80,
        K.SCENARIO_TIMEOUT: 0.70,
        K.YIELD_EMERGENCY_VEHICLE: 0.70,
    }
)
LB21_VALUES: Mapping[K, float] = MappingProxyType(
    {
        K.COLLISION_PEDESTRIAN: 1.0,
        K.COLLISION_VEHICLE: 0.7,
        K.COLLISION_LAYOUT: 0.6,
        K.RED_LIGHT: 0.4,
        K.STOP_SIGN: 0.25,
        K.SCENARIO_TIMEOUT: 0.4,
        K.YIELD_EMERGENCY_VEHICLE: 0.4,
    }
)
LB1_KINDS = frozenset(
    {K.COLLISION_PEDESTRIAN, K.COLLISION_VEHICLE, K.COLLISION_LAYOUT, K.RED_LIGHT, K.STOP_SIGN, K.OUTSIDE_ROUTE_LANES}
)
ALL_KINDS = frozenset(K)


@dataclass(frozen=True)
class RuleSet:
    """factors: per-event multiplicative factors p_i (also the p_i of the Infraction Rate Score);
    combine "product" multiplies them, "sum" divides by 1 + the sum of `values`;
    min_speed_weight: a minimum-speed event at pct % costs weight x (1 - pct / 100)."""

    name: str
    description: str
    scored: frozenset[K]
    factors: Mapping[K, float] = field(default_factory=lambda: LB2_FACTORS)
    combine: str = "product"
    values: Mapping[K, float] = field(default_factory=dict)
    min_speed_weight: float = 0.3
    min_speed_reference: str = "leaderboard"  # whose speed the minimum-speed rule compares with

    def __post_init__(self) -> None:
        if self.min_speed_reference not in MIN_SPEED_REFERENCES:
            raise PribootError(f"rule set {self.name}: unknown minimum-speed reference {self.min_speed_reference!r}")
        if self.combine not in ("product", "sum"):
            raise PribootError(f"rule set {self.name}: combine must be 'product' or 'sum', got {self.combine!r}")
        for kind, p in self.factors.items():
            if not 0.0 <= p <= 1.0:
                raise PribootError(f"rule set {self.name}: factor of {kind.value} must lie in [0, 1], got {p}")
        if self.combine == "sum" and not all(k in self.values for k in self.factors if k in self.scored):
            raise PribootError(f"rule set {self.name}: a sum rule set needs a value for every scored factor")


RULE_SETS: dict[str, RuleSet] = {
    r.name: r
    for r in (
        RuleSet("lb2", "CARLA Leaderboard 2.0: product of factors, outside-lanes and minimum-speed terms", ALL_KINDS),
        RuleSet(
            "lb2-flow",
            "lb2, the minimum speed against traffic heading the ego's way (priboot's before suite version 2)",
            ALL_KINDS,
            min_speed_reference="flow",
        ),
        RuleSet("lb1", "CARLA Leaderboard 1.0: five factors and outside lanes, no min speed or yielding", LB1_KINDS),
        RuleSet(
            "lb21",
            "Leaderboard 2.1 branch: (1 - outside) / (1 + sum of values)",
            ALL_KINDS,
            combine="sum",
            values=LB21_VALUES,
            min_speed_weight=0.4,
        ),
        RuleSet("bench2drive", "Bench2Drive: Leaderboard 2.0 minus the minimum-speed term", ALL_KINDS - {K.MIN_SPEED}),
    )
}
DEFAULT_RULES = "lb2"


def rule_set(name: str) -> RuleSet:
    try:
        return RULE_SETS[name]
    except KeyError:
        raise PribootError(f"unknown rule set {name!r}; known: {', '.join(RULE_SETS)}") from None
