"""Route sets: the JSON file format, validation against a town, and sampling.

Format (version 2; version 1, without scenarios, is still read)::

    {
      "format": "priboot-routes",
      "version": 2,
      "routes": [
        {
          "id": "grid-000",            # unique within the file
          "town": "grid",              # built-in town name or path to a .net.xml(.gz)
          "edges": ["A0A1", "A1B1"],   # ordered SUMO edge ids, each connected to the next
          "start_offset_m": 5.0,       # where the ego starts on the first edge
          "density": "regular",        # background traffic: empty | regular | dense
          "seed": 1234,                # seeds SUMO and the background traffic
          "scenarios": [               # optional (priboot.scenarios): trouble along the route
            {"kind": "Accident",       # an LB2.0 scenario name
             "trigger_m": 120.0,       # route progress where it starts (its clock too)
             "clear_m": 170.5,         # optional: where it counts as passed (the kind's default)
             "timeout_s": 60.0,        # optional: time allowed from trigger to clearing
             "params": {"distance_m": 40.0}}  # optional: the kind's parameters
          ]
        }
      ]
    }
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from logs.errors import PribootError
from logs.json_file import json_kind
from logs.outputs import check_file_name
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.route_defaults import DEFAULT_DENSITY, DEFAULT_MIN_ROUTE_LENGTH_M, DEFAULT_SAMPLING_SEED
from priboot.scenarios.base import ScenarioSpec
from priboot.scenarios.placement import scenarios_problem
from priboot.scenarios.spec import scenario_from_dict
from priboot.sim.traffic import DENSITIES

MAX_SEED = 2**31 - 1  # SUMO's --seed is a 32-bit int

FORMAT = "priboot-routes"
VERSION = 2
READ_VERSIONS = (1, 2)
TURN_DIRECTIONS = ("l", "r", "L", "R")


@dataclass(frozen=True)
class Route:
    id: str
    town: str
    edges: tuple[str, ...]
    start_offset_m: float = 5.0
    density: str = "regular"
    seed: int = 0
    scenarios: tuple[ScenarioSpec, ...] = ()

    def __post_init__(self) -> None:
        check_route_id(self.id)
        if not self.edges:
            raise PribootError(f"route {self.id!r}: the edge list is empty")
        if self.density not in DENSITIES:
            raise PribootError(f"route {self.id!r}: unknown density {self.density!r}; known: {', '.join(DENSITIES)}")
        if not math.isfinite(self.start_offset_m) or self.start_offset_m < 0:
            raise PribootError(f"route {self.id!r}: start_offset_m must be finite and >= 0, got {self.start_offset_m}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_SEED:
            raise PribootError(f"route {self.id!r}: seed must be an integer within 0-{MAX_SEED}, got {self.seed!r}")
        triggers = [s.trigger_m for s in self.scenarios]
        if triggers != sorted(triggers):
            raise PribootError(f"route {self.id!r}: scenarios must be listed in the order of their trigger_m")


def check_route_id(route_id: object) -> str:
    """A route id names files (logs, records, bags, shards), so it must be a safe file name
    (`logs.outputs.check_file_name`). Raises PribootError naming the id."""
    if not isinstance(route_id, str) or not route_id:
        raise PribootError(f"a route needs a non-empty string id, got {route_id!r}")
    return check_file_name(route_id, "route id")


def route_file_name(route_id: object, suffix: str = "") -> str:
    """The one way a route id becomes a file name (`suffix` like ".mcap"): the id as it is,
    once checked, so no id can reach outside the directory it is written in."""
    return check_route_id(route_id) + suffix


def validate_route(town: Town, route: Route) -> None:
    """Every edge exists and carries cars, each edge connects to the next, and the scenarios fit
    the route (priboot.scenarios.placement.scenarios_problem)."""
    for edge in route.edges:
        if edge not in town.edge_function:
            raise PribootError(f"route {route.id!r}: edge {edge!r} is not in town {town.name!r}")
        if edge not in town.vehicle_edges_set:
            raise PribootError(f"route {route.id!r}: edge {edge!r} carries no cars")
    for a, b in zip(route.edges, route.edges[1:], strict=False):
        if b not in town.successors.get(a, {}):
            raise PribootError(f"route {route.id!r}: broken link, edge {a!r} does not connect to {b!r}")
    first_m = town.lanes[town.edge_lanes[route.edges[0]][0]].length_m
    if route.start_offset_m >= first_m:
        raise PribootError(f"route {route.id!r}: start_offset_m {route.start_offset_m} is beyond its first edge "
                           f"{route.edges[0]!r} ({first_m:.1f} m long)")  # fmt: skip
    if route.scenarios:
        problem = scenarios_problem(town, build_route_path(town, route.edges, route.start_offset_m), route.scenarios)
        if problem is not None:
            raise PribootError(f"route {route.id!r}: {problem}")


ROUTE_KEYS = {"id", "town", "edges", "start_offset_m", "density", "seed", "scenarios"}


def route_from_dict(item: dict) -> Route:
    """A route as `route_to_dict` writes it. Raises KeyError, TypeError, ValueError or
    PribootError (a bad id, edge list or density, an unknown key); callers name the file."""
    if not isinstance(item, dict):
        raise TypeError(f"a route must be an object, got {type(item).__name__}")
    unknown = set(item) - ROUTE_KEYS
    if unknown:
        raise ValueError(f"unknown key(s) {sorted(unknown)}")
    if not isinstance(item["town"], str) or not isinstance(item["edges"], list):
        raise TypeError("town must be a string and edges a list of edge ids")
    return Route(
        id=item["id"],
        town=item["town"],
        edges=tuple(str(e) for e in item["edges"]),
        start_offset_m=_number(item.get("start_offset_m", 5.0), "start_offset_m"),
        density=str(item.get("density", "regular")),
        seed=item.get("seed", 0),
        scenarios=_scenarios(item.get("scenarios", [])),
    )


def _scenarios(items: object) -> tuple[ScenarioSpec, ...]:
    if not isinstance(items, list):
        raise TypeError(f"scenarios must be a list of scenario objects, got {type(items).__name__}")
    return tuple(scenario_from_dict(item) for item in items)


def route_to_dict(route: Route) -> dict:
    """The route as its file holds it; "scenarios" only where it has some (a version 1 route
    reads the same)."""
    data = {**asdict(route), "edges": list(route.edges)}
    data.pop("scenarios")
    if route.scenarios:
        data["scenarios"] = [s.to_dict() for s in route.scenarios]
    return data


ROUTE_SET = json_kind(
    "a priboot route set (.json)", lambda data: isinstance(data, dict) and data.get("format") == FORMAT
)


def save_routes(routes: list[Route], path: Path) -> None:
    from logs.atomic import write_atomically

    data = {"format": FORMAT, "version": VERSION, "routes": [route_to_dict(r) for r in routes]}
    write_atomically(Path(path), (json.dumps(data, indent=1) + "\n").encode())


def _number(value: object, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{key} must be a number, got {value!r}")
    return float(value)


def load_routes(path: Path | str) -> list[Route]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PribootError(f"route file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PribootError(f"route file {path} cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise PribootError(f"route file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise PribootError(f'route file {path} is not a priboot route set (expected "format": "{FORMAT}")')
    if data.get("version") not in READ_VERSIONS:
        raise PribootError(
            f"route file {path}: unsupported version {data.get('version')!r} "
            f"(this priboot reads {', '.join(map(str, READ_VERSIONS))})"
        )
    routes: list[Route] = []
    items = data.get("routes", [])
    if not isinstance(items, list):
        raise PribootError(f'route file {path}: "routes" must be a list of route objects, got {type(items).__name__}')
    for i, item in enumerate(items):
        try:
            routes.append(route_from_dict(item))
        except KeyError as exc:
            raise PribootError(f"route file {path}: route #{i} lacks {exc.args[0]!r}") from None
        except PribootError as exc:
            raise PribootError(f"route file {path}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise PribootError(f"route file {path}: route #{i}: {exc}") from None
    if not routes:
        raise PribootError(f"route file {path} holds no routes")
    ids = [r.id for r in routes]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise PribootError(f"route file {path}: route id {dup!r} appears twice")
    return routes


def sample_routes(
    town: Town,
    count: int,
    min_length_m: float = DEFAULT_MIN_ROUTE_LENGTH_M,
    seed: int = DEFAULT_SAMPLING_SEED,
    density: str = DEFAULT_DENSITY,
    min_turns: int = 1,
    max_tries: int = 2000,
) -> list[Route]:
    """Random walks over the car network: no U-turns, no edge twice, at least `min_turns`
    left or right turns at junctions, at least `min_length_m` long."""
    if count < 1:
        raise PribootError(f"route count must be >= 1, got {count}")
    if not 0 < min_length_m < math.inf:
        raise PribootError(f"the minimum route length must be a positive number of metres, got {min_length_m}")
    if density not in DENSITIES:
        raise PribootError(f"unknown density {density!r}; known: {', '.join(DENSITIES)}")
    rng = np.random.default_rng(seed)
    edges = sorted(town.vehicle_edges_set)
    if not edges:
        raise PribootError(f"town {town.name!r} ({town.path}) has no road a passenger car may use: no route to drive")
    routes: list[Route] = []
    for _ in range(max_tries):
        if len(routes) == count:
            break
        walk = [edges[rng.integers(len(edges))]]
        turns, length = 0, 0.0
        while length < min_length_m:
            options = {e: d for e, d in sorted(town.successors.get(walk[-1], {}).items()) if d != "t" and e not in walk}
            if not options:
                break
            nxt = list(options)[rng.integers(len(options))]
            turns += options[nxt] in TURN_DIRECTIONS
            walk.append(nxt)
            length = build_route_path(town, walk, 5.0).length_m
        if length < min_length_m or turns < min_turns:
            continue
        routes.append(
            Route(
                id=f"{town.name}-{seed}-{len(routes):03d}",
                town=town.source,
                edges=tuple(walk),
                start_offset_m=round(min(5.0, 0.5 * town.lanes[town.edge_lanes[walk[0]][0]].length_m), 2),
                density=density,
                seed=int(rng.integers(0, 2**31 - 1)),
            )
        )
    if len(routes) < count:
        raise PribootError(
            f"could only sample {len(routes)} of {count} routes of >= {min_length_m:.0f} m with >= {min_turns} turns "
            f"in town {town.name!r}; try a shorter --min-length-m"
        )
    return routes
