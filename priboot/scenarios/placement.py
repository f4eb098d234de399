"""Scenarios placed on routes at valid trigger points (`priboot routes sample --scenarios`)."""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np

from logs.errors import PribootError
from priboot.map.route_path import RoutePath, build_route_path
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


TRIGGER_TOLERANCE_M = 2.5  # half the trigger scan's step (scan_trigger_points): a file's trigger is one of them


def scenarios_problem(town: Town, path: RoutePath, specs: tuple[ScenarioSpec, ...]) -> str | None:
    """Why `specs` cannot stand on the route `path` of `town`, or None: each kind must have room
    at its trigger with its parameters (the very test `routes sample` places them by), clear no
    earlier than its scene is passed and before the route ends, and no two may overlap. A
    scenario that fits no route (an Accident 1e9 m ahead) would stage nothing and still count
    as passed; two at one place would double the penalty."""
    for spec in specs:
        kind = KINDS[spec.kind]
        params = kind.parse_params(spec.params)
        scene_m = spec.trigger_m + kind.clear_after_m(params)
        if spec.clear_m > path.length_m:
            return (f"scenario {spec.kind!r} clears at {spec.clear_m:.1f} m, beyond the route's end "
                    f"({path.length_m:.1f} m)")  # fmt: skip
        if spec.clear_m + 1e-6 < scene_m:
            return (f"scenario {spec.kind!r} clears at {spec.clear_m:.1f} m, before its scene is passed "
                    f"({scene_m:.1f} m with its parameters)")  # fmt: skip
        points = kind.trigger_points(town, path, params)
        if not any(abs(p - spec.trigger_m) <= TRIGGER_TOLERANCE_M for p in points):
            room = f"it has room at {_shown_points(points)}" if points else "it has room nowhere on this route"
            return (f"scenario {spec.kind!r} has no room at trigger_m {spec.trigger_m:.1f} with its parameters "
                    f"{spec.params}; {room}")  # fmt: skip
    ordered = sorted(specs, key=lambda s: s.trigger_m)
    for first, second in zip(ordered, ordered[1:], strict=False):
        if second.trigger_m < first.clear_m:
            return (f"scenarios {first.kind!r} ({first.trigger_m:.1f}-{first.clear_m:.1f} m) and {second.kind!r} "
                    f"({second.trigger_m:.1f}-{second.clear_m:.1f} m) overlap")  # fmt: skip
    return None


def _shown_points(points: list[float]) -> str:
    shown = ", ".join(f"{p:.0f}" for p in points[:6])
    return f"{shown}{', ...' if len(points) > 6 else ''} m"
