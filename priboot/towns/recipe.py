"""Town recipes: readable TOML files that say how netgenerate and netconvert build a town."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from logs.errors import PribootError

RECIPE_DIR = Path(__file__).parent / "recipes"
GENERATORS = ("grid", "spider", "rand")
CONTROLLED_TYPES = ("traffic_light", "allway_stop", "priority_stop")
JUNCTION_TYPES = (*CONTROLLED_TYPES, "priority", "right_before_left")


@dataclass(frozen=True)
class JunctionRule:
    """Junctions whose node id matches `match` get `type`, before the random shares apply."""

    match: str
    type: str


@dataclass(frozen=True)
class StreetRule:
    """Streets whose edge id matches `match` get these lanes, speed and priority."""

    match: str
    lanes: int
    speed_mps: float
    priority: int = 1


@dataclass(frozen=True)
class TownRecipe:
    name: str
    description: str
    generator: str
    seed: int
    netgenerate: dict[str, object]
    junction_shares: dict[str, float]
    junction_rules: tuple[JunctionRule, ...]
    street_rules: tuple[StreetRule, ...]
    source_text: str  # the recipe file's bytes, decoded: part of the cache key

    def __post_init__(self) -> None:
        where = f"town recipe '{self.name}'"
        if self.generator not in GENERATORS:
            raise PribootError(f"{where}: generator must be one of {GENERATORS}, got {self.generator!r}")
        for kind, share in self.junction_shares.items():
            if kind not in CONTROLLED_TYPES:
                raise PribootError(f"{where}: unknown junction type {kind!r} in [junctions]")
            if not 0.0 <= share <= 1.0:
                raise PribootError(f"{where}: junction share {kind} = {share} is not in [0, 1]")
        if sum(self.junction_shares.values()) > 1.0 + 1e-9:
            raise PribootError(f"{where}: junction shares add up to more than 1")
        for rule in self.junction_rules:
            if rule.type not in JUNCTION_TYPES:
                raise PribootError(f"{where}: junction_rule type {rule.type!r} is not one of {JUNCTION_TYPES}")
            _compile(rule.match, where)
        for street in self.street_rules:
            _compile(street.match, where)
            if not 1 <= street.lanes <= 4:
                raise PribootError(f"{where}: street_rule lanes must be 1-4, got {street.lanes}")
            if street.speed_mps <= 0:
                raise PribootError(f"{where}: street_rule speed_mps must be positive")


def _compile(pattern: str, where: str) -> re.Pattern[str]:
    try:
        return re.compile(pattern)
    except re.error as exc:
        raise PribootError(f"{where}: bad regular expression {pattern!r}: {exc}") from None


def recipe_names() -> list[str]:
    return sorted(p.stem for p in RECIPE_DIR.glob("*.toml"))


def load_recipe(name: str) -> TownRecipe:
    path = RECIPE_DIR / f"{name}.toml"
    if not path.is_file():
        raise PribootError(f"unknown town {name!r}; known towns: {', '.join(recipe_names())}")
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PribootError(f"{path}: not valid TOML: {exc}") from None
    known = {"description", "generator", "seed", "netgenerate", "junctions", "junction_rule", "street_rule"}
    unknown = set(data) - known
    if unknown:
        raise PribootError(f"{path}: unknown key(s) {sorted(unknown)}")
    try:
        return TownRecipe(
            name=name,
            description=str(data.get("description", "")),
            generator=str(data["generator"]),
            seed=int(data.get("seed", 0)),
            netgenerate=dict(data.get("netgenerate", {})),
            junction_shares={k: float(v) for k, v in data.get("junctions", {}).items()},
            junction_rules=tuple(JunctionRule(**r) for r in data.get("junction_rule", [])),
            street_rules=tuple(StreetRule(**r) for r in data.get("street_rule", [])),
            source_text=text,
        )
    except (KeyError, TypeError) as exc:
        raise PribootError(f"{path}: malformed recipe: {exc}") from None
