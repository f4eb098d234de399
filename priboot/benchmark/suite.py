"""Benchmark suites: named conditions, each a fixed list of routes with the autopilot's figures
on them, in one versioned JSON file shipped with priboot (`priboot/benchmark/suites/`).

    {"format": "priboot-suite", "version": 1, "name": "small", "suite_version": 1, "what": "...",
     "conditions": [{"name": "train-regular", "what": "...", "routes": [<route-set entries>],
                     "autopilot": {"ds": 88.0, "rc": 99.1, "irs": 86.0, "km": 3.9,
                                   "per_km": {"collisions_vehicle": 0.0, ...}}}]}

The routes are the route-set format's entries (priboot.sim.routes); `autopilot` holds SUMO's own
driver's figures on exactly those routes and traffic seeds (`benchmarks/make_suites.py` drives
them), so a run compares against them without driving the autopilot again.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.json_file import json_kind, read_json
from logs.outputs import check_file_name
from metrics.events import InfractionKind
from priboot.map.town import Town, cached_town
from priboot.sim.routes import Route, route_from_dict, route_to_dict, validate_route

SUITE_DIR = Path(__file__).parent / "suites"
FORMAT, VERSION = "priboot-suite", 1


@dataclass(frozen=True)
class Condition:
    name: str
    what: str
    routes: tuple[Route, ...]
    autopilot: dict[str, Any] | None = None  # stored figures: ds, rc, irs, km, per_km

    def __post_init__(self) -> None:
        check_file_name(self.name, "condition name")  # it names the condition's results file
        if self.autopilot is not None:
            check_autopilot_figures(self.autopilot, len(self.routes), f"condition {self.name!r}")


_PERCENT_FIGURES = ("ds", "rc", "irs")


def check_autopilot_figures(figures: object, routes: int | None, where: str) -> None:
    """Figures as `priboot.benchmark.run.figures` writes them (a suite's stored autopilot's, a
    summary's), for exactly `routes` routes (None: any count): percentages in 0-100, km and
    per-km rates finite and >= 0, per-km keys infraction kinds."""

    def number(value: object) -> bool:
        return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)

    if not isinstance(figures, dict):
        raise PribootError(f"{where}: autopilot figures must be an object (routes, ds, rc, irs, km, per_km), "
                           f"got {figures!r}")  # fmt: skip
    count = figures.get("routes")
    if isinstance(count, bool) or not isinstance(count, int) or count < 0 or routes not in (None, count):
        raise PribootError(f"{where}: the autopilot's figures are for {figures.get('routes')!r} routes, "
                           f"the condition holds {routes}")  # fmt: skip
    for key in _PERCENT_FIGURES:
        if not number(figures.get(key)) or not 0 <= figures[key] <= 100:
            raise PribootError(f"{where}: autopilot {key} must be a number within 0-100, got {figures.get(key)!r}")
    if not number(figures.get("km")) or figures["km"] < 0:
        raise PribootError(f"{where}: autopilot km must be a number >= 0, got {figures.get('km')!r}")
    per_km = figures.get("per_km", {})
    kinds = {k.value for k in InfractionKind}
    if not isinstance(per_km, dict) or not all(k in kinds and number(v) and v >= 0 for k, v in per_km.items()):
        raise PribootError(f"{where}: autopilot per_km must map infraction kinds to rates >= 0, got {per_km!r}")


@dataclass(frozen=True)
class Suite:
    name: str
    suite_version: int
    what: str
    conditions: tuple[Condition, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "version": VERSION, "name": self.name, "suite_version": self.suite_version,
            "what": self.what,
            "conditions": [{"name": c.name, "what": c.what, "routes": [route_to_dict(r) for r in c.routes],
                            "autopilot": c.autopilot} for c in self.conditions],
        }  # fmt: skip


SUITE_FILE_KIND = json_kind(
    "a priboot benchmark suite (.json)", lambda data: isinstance(data, dict) and data.get("format") == FORMAT
)


def suite_names() -> list[str]:
    return sorted(p.stem for p in SUITE_DIR.glob("*.json"))


def load_suite(name_or_path: str) -> Suite:
    """A shipped suite by name, or a suite file by path; one-line errors name the file."""
    path = Path(name_or_path)
    if not name_or_path.endswith(".json"):
        path = SUITE_DIR / f"{name_or_path}.json"
        if not path.is_file():
            raise PribootError(f"unknown benchmark suite {name_or_path!r}; shipped: {', '.join(suite_names())}")
    data = read_json(path, "suite file")
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION:
        raise PribootError(f"suite file {path} is not a {FORMAT} file of version {VERSION}")
    try:
        conditions = tuple(
            Condition(
                c["name"], str(c.get("what", "")), tuple(route_from_dict(r) for r in c["routes"]), c.get("autopilot"),
            )
            for c in data["conditions"]
        )  # fmt: skip
        suite = Suite(str(data["name"]), int(data["suite_version"]), str(data.get("what", "")), conditions)
    except (KeyError, TypeError, ValueError) as exc:
        raise PribootError(f"suite file {path} is malformed: {type(exc).__name__}: {exc}") from None
    except PribootError as exc:
        raise PribootError(f"suite file {path}: {exc}") from None
    names = [c.name for c in suite.conditions]
    if not conditions or len(set(names)) != len(names) or not all(c.routes for c in conditions):
        raise PribootError(f"suite file {path}: conditions must be named uniquely and hold routes")
    for c in conditions:  # a route's id names its log and its record: a second one would write over the first
        seen: set[str] = set()
        for route in c.routes:
            if route.id in seen:
                raise PribootError(f"suite file {path}: condition {c.name!r}: route id {route.id!r} appears twice")
            seen.add(route.id)
    return suite


def validate_suite_routes(suite: Suite, progress: bool = False) -> None:
    """Every route of the suite holds in its town (edges, links, scenarios that fit: the checks
    of a route file, priboot.sim.routes.validate_route); one line naming condition and route."""
    towns: dict[str, Town] = {}
    for c in suite.conditions:
        for route in c.routes:
            try:
                validate_route(cached_town(towns, route.town), route)
            except PribootError as exc:
                raise PribootError(f"suite {suite.name!r}: condition {c.name!r}: {exc}") from None


def save_suite(suite: Suite, path: Path) -> None:
    write_atomically(Path(path), (json.dumps(suite.to_dict(), indent=1) + "\n").encode())
