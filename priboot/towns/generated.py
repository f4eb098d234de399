"""Procedurally generated towns: `gen:<family>:<seed>` works wherever a town name does.

MetaDrive's lesson: a driving policy generalises to unseen maps as the number of distinct
training maps grows. Each (family, seed) is a town recipe drawn from the seed (netgenerate's
graph and its parameters, junction-control shares) plus street geometry applied to the plain
XML before netconvert (seeded, in sorted id order): node jitter (uneven blocks, odd angles),
streets removed (T-junctions), bowed streets (curves), one-way streets, lane counts 1-4 and
speed limits 30-70 km/h per street. The build is the built-in towns' (the same checks, the
same cache, SUMO's header stripped): one name always gives the same bytes.

Families:
  grid       uneven blocks: jittered grid nodes, some streets removed (T-junctions)
  irregular  netgenerate's random networks with acute and obtuse junctions (down to 30 deg)
  radial     avenues and ring roads around a centre (spider), rings of varied spacing
  arterial   a grid crossed by fast multi-lane arterials, side streets at 30 km/h
  curved     a jittered grid whose streets bow sideways (curves in both directions)
  oneway     a grid with one-way streets (in pairs of opposite directions) and 1-4 lanes
"""

from __future__ import annotations

import json
import random
import re
from dataclasses import dataclass

from logs.errors import PribootError
from priboot.towns.recipe import TownRecipe

PREFIX = "gen:"
GENERATOR_VERSION = "1"
FAMILIES = ("grid", "irregular", "radial", "arterial", "curved", "oneway")
MAX_SEED = 2**31 - 1
SPEEDS_MPS = (8.33, 11.11, 13.89, 16.67, 19.44)  # 30, 40, 50, 60, 70 km/h
_SEED = r"(0|[1-9]\d*)"  # one spelling a seed: gen:grid:01 is not a second name of gen:grid:1
_NAME = re.compile(rf"^gen:([a-z]+):{_SEED}$")
_RANGE = re.compile(rf"^gen:([a-z]+):{_SEED}-{_SEED}$")


@dataclass(frozen=True)
class StreetGeometry:
    """What is done to the plain XML streets of a generated town before netconvert."""

    jitter_m: float = 0.0  # each inner node moved by up to this, in x and y
    remove_share: float = 0.0  # share of inner streets removed (kept connected)
    bow_m: float = 0.0  # each street's middle moved sideways by up to this
    oneway_share: float = 0.0  # share of streets made one-way (kept strongly connected)
    max_lanes: int = 2
    speeds_mps: tuple[float, ...] = (13.89,)
    arterials: int = 0  # grid lines (rows or columns) made fast multi-lane arterials


def is_generated(town: str) -> bool:
    return town.startswith(PREFIX)


def parse_generated(town: str) -> tuple[str, int]:
    """(family, seed) of a `gen:<family>:<seed>` name, or a one-line error."""
    match = _NAME.match(town)
    if match is None:
        raise PribootError(f"generated town {town!r} must be gen:<family>:<seed>, the seed without leading zeros, "
                           f"e.g. gen:irregular:17; families: {', '.join(FAMILIES)}")  # fmt: skip
    family, seed = match.group(1), int(match.group(2))
    if family not in FAMILIES:
        raise PribootError(f"unknown generated-town family {family!r} in {town!r}; families: {', '.join(FAMILIES)}")
    if seed > MAX_SEED:
        raise PribootError(f"generated town {town!r}: seed must be within 0-{MAX_SEED}")
    return family, seed


def expand_town_names(towns: tuple[str, ...]) -> tuple[str, ...]:
    """Town names with `gen:<family>:<a>-<b>` ranges expanded (a job may list gen:irregular:0-99)."""
    out: list[str] = []
    for town in towns:
        match = _RANGE.match(town)
        if match is None:
            out.append(town)
            continue
        family, first, last = match.group(1), int(match.group(2)), int(match.group(3))
        if last < first or last - first >= 10_000:
            raise PribootError(f"town range {town!r} must go up, by at most 10,000 towns")
        out += [f"{PREFIX}{family}:{seed}" for seed in range(first, last + 1)]
    return tuple(out)


def generated_recipe(town: str) -> tuple[TownRecipe, StreetGeometry]:
    """The recipe and street geometry a generated town's name stands for."""
    family, seed = parse_generated(town)
    rng = random.Random(f"{family}:{seed}:{GENERATOR_VERSION}")
    netgenerate: dict[str, object]
    generator = "grid"
    if family in ("grid", "curved", "oneway", "arterial"):
        netgenerate = {
            "grid.x-number": rng.randint(3, 6), "grid.y-number": rng.randint(3, 6),
            "grid.x-length": rng.choice((80, 100, 120, 140, 160)), "grid.y-length": rng.choice((80, 100, 120, 140)),
            "grid.attach-length": 60,
        }  # fmt: skip
    elif family == "irregular":
        generator = "rand"
        netgenerate = {
            "rand.iterations": rng.randint(40, 90), "rand.min-distance": rng.choice((60, 70, 80)),
            "rand.max-distance": rng.choice((130, 160, 190)), "rand.min-angle": rng.choice((30, 35, 45)),
            "rand.connectivity": 0.95, "rand.neighbor-dist5": 3, "rand.neighbor-dist6": 1,
        }  # fmt: skip
    else:  # radial
        generator = "spider"
        netgenerate = {
            "spider.arm-number": rng.randint(4, 8), "spider.circle-number": rng.randint(2, 4),
            "spider.space-radius": rng.choice((70, 90, 110)), "spider.omit-center": rng.random() < 0.3,
        }  # fmt: skip
    netgenerate |= {"default.lanenumber": 1, "default.speed": 13.89}
    geometry = {
        "grid": StreetGeometry(jitter_m=18.0, remove_share=0.12, max_lanes=3, speeds_mps=SPEEDS_MPS[1:4]),
        "irregular": StreetGeometry(max_lanes=3, speeds_mps=SPEEDS_MPS[:4]),
        "radial": StreetGeometry(jitter_m=8.0, max_lanes=2, speeds_mps=SPEEDS_MPS[:3]),
        "arterial": StreetGeometry(jitter_m=6.0, max_lanes=2, speeds_mps=SPEEDS_MPS[:2], arterials=rng.randint(2, 3)),
        "curved": StreetGeometry(jitter_m=12.0, bow_m=12.0, max_lanes=2, speeds_mps=SPEEDS_MPS[:3]),
        "oneway": StreetGeometry(jitter_m=8.0, oneway_share=0.35, max_lanes=4, speeds_mps=SPEEDS_MPS[1:4]),
    }[family]
    shares = {"traffic_light": round(rng.uniform(0.25, 0.45), 2), "allway_stop": round(rng.uniform(0.1, 0.2), 2),
              "priority_stop": round(rng.uniform(0.1, 0.2), 2)}  # fmt: skip
    name = f"gen-{family}-{seed}"
    description = f"generated {family} town, seed {seed}"
    source = json.dumps({"generator_version": GENERATOR_VERSION, "family": family, "seed": seed,
                         "netgenerate": netgenerate, "junctions": shares, "geometry": geometry.__dict__},
                        sort_keys=True)  # fmt: skip
    recipe = TownRecipe(name, description, generator, rng.randint(0, 10_000), netgenerate, shares, (), (), source)
    return recipe, geometry
