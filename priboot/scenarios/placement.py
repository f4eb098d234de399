"""Scenarios placed on routes at valid trigger points (`priboot routes sample --scenarios`)."""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np

from logs.errors import PribootError
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.scenarios import KINDS
from priboot.scenarios.base import ScenarioSpec
from priboot.scenarios.spec import kind_spec

SPACING_M = 20.0  # between one scenario's clearing point and the next one's trigger
# A scenario clears this far before the route's end at least: the route is complete (and the
# drive over) once the ego is within 10 m of its end (metrics.monitor.GOAL_DISTANCE_M).
END_MARGIN_M = 15.0


class _Route(Protocol):  # priboot.sim.routes.Route, which this lower room does not import
    id: str
    edges: tuple[str, ...]
    start_offset_m: float
    scenarios: tuple[ScenarioSpec, ...]


def parse_kinds(text: str) -> list[str]:
    """Kind names from a comma-separated list (LB2.0 names or aliases), each checked."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise PribootError("--scenarios needs at least one scenario kind")
    for name in names:
        if name not in KINDS:
            raise PribootError(f"unknown scenario kind {name!r}; known: {', '.join(sorted(KINDS))}")
    return [KINDS[n].name for n in names]


def place_scenarios(
    town: Town, routes: list[_Route], kinds: list[str], seed: int, require_every_kind: bool = True
) -> list[_Route]:
    """Each route gets each kind once where the route has room for it (random valid trigger
    points, in order along the route, never overlapping). Raises PribootError when a kind
    finds room on none of the routes (unless not `require_every_kind`: a dataset job over many
    towns places what each town has room for)."""
    rng = np.random.default_rng(seed)
    placed_routes, placed = [], dict.fromkeys(kinds, 0)
    for route in routes:
        path = build_route_path(town, route.edges, route.start_offset_m)
        specs: list[ScenarioSpec] = []
        for name in [kinds[i] for i in rng.permutation(len(kinds))]:
            kind = KINDS[name]
            params = kind.parse_params({})
            clear_after = kind.clear_after_m(params)
            free = [
                p for p in kind.trigger_points(town, path, params)
                if p + clear_after + END_MARGIN_M <= path.length_m and all(
                    p >= s.clear_m + SPACING_M or p + clear_after + SPACING_M <= s.trigger_m for s in specs
                )
            ]  # fmt: skip
            if not free:
                continue
            trigger = float(free[int(rng.integers(len(free)))])
            specs.append(kind_spec(name, trigger, params))
            placed[name] += 1
        placed_routes.append(replace(route, scenarios=tuple(sorted(specs, key=lambda s: s.trigger_m))))
    missing = [k for k, n in placed.items() if n == 0]
    if missing and require_every_kind:
        raise PribootError(
            f"no route on {town.name!r} has room for scenario kind(s) {', '.join(missing)} "
            "(try more or longer routes, or another town)"
        )
    return placed_routes
