"""Scenarios in route files: a route entry's "scenarios" list, read with each kind's defaults
filled in and every value checked (one-line errors), and written back in full."""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

from logs.errors import PribootError
from priboot.scenarios import KINDS
from priboot.scenarios.base import ScenarioSpec

SPEC_KEYS = {"kind", "trigger_m", "clear_m", "timeout_s", "params"}


def scenario_from_dict(item: object) -> ScenarioSpec:
    """A ScenarioSpec from a route file's object: `kind` and `trigger_m` required; `clear_m`,
    `timeout_s` and `params` default to the kind's. Raises PribootError naming what is wrong."""
    if not isinstance(item, dict):
        raise PribootError(f"a scenario must be an object, got {type(item).__name__}")
    unknown = sorted(set(item) - SPEC_KEYS)
    if unknown:
        raise PribootError(f"scenario: unknown key(s) {unknown}; known: {', '.join(sorted(SPEC_KEYS))}")
    name = item.get("kind")
    if name not in KINDS:
        raise PribootError(f"unknown scenario kind {name!r}; known: {', '.join(sorted(KINDS))}")
    kind = KINDS[name]
    if "trigger_m" not in item:
        raise PribootError(f"scenario {name!r} lacks 'trigger_m'")
    params: Any = item.get("params", {})
    if not isinstance(params, dict):
        raise PribootError(f"scenario {name!r}: params must be an object, got {type(params).__name__}")
    parsed = kind.parse_params(params)
    trigger = item["trigger_m"]
    if isinstance(trigger, bool) or not isinstance(trigger, int | float):
        raise PribootError(f"scenario {name!r}: trigger_m must be a number, got {trigger!r}")
    spec = kind_spec(kind.name, float(trigger), parsed)
    return replace(spec, clear_m=item.get("clear_m", spec.clear_m), timeout_s=item.get("timeout_s", spec.timeout_s))


def kind_spec(name: str, trigger_m: float, params: Any = None) -> ScenarioSpec:
    """A scenario of kind `name` at `trigger_m` with the kind's clearing distance and timeout;
    `params`: the kind's Params (default: its defaults)."""
    kind = KINDS[name]
    params = kind.parse_params({}) if params is None else params
    return ScenarioSpec(kind.name, trigger_m, trigger_m + kind.clear_after_m(params), kind.timeout_s, asdict(params))
