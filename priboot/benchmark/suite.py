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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.json_file import read_json
from priboot.sim.routes import Route, route_to_dict

SUITE_DIR = Path(__file__).parent / "suites"
FORMAT, VERSION = "priboot-suite", 1


@dataclass(frozen=True)
class Condition:
    name: str
    what: str
    routes: tuple[Route, ...]
    autopilot: dict[str, Any] | None = None  # stored figures: ds, rc, irs, km, per_km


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
                str(c["name"]), str(c.get("what", "")),
                tuple(Route(**{**r, "edges": tuple(r["edges"])}) for r in c["routes"]), c.get("autopilot"),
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
    return suite


def save_suite(suite: Suite, path: Path) -> None:
    write_atomically(Path(path), (json.dumps(suite.to_dict(), indent=1) + "\n").encode())
