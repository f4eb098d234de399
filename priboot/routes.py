"""Route sets: the JSON file format, validation against a town, and sampling.

Format (version 1)::

    {
      "format": "priboot-routes",
      "version": 1,
      "routes": [
        {
          "id": "grid-000",            # unique within the file
          "town": "grid",              # built-in town name or path to a .net.xml(.gz)
          "edges": ["A0A1", "A1B1"],   # ordered SUMO edge ids, each connected to the next
          "start_offset_m": 5.0,       # where the ego starts on the first edge
          "density": "regular",        # background traffic: empty | regular | dense
          "seed": 1234                 # seeds SUMO and the background traffic
        }
      ]
    }
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from logs.errors import PribootError
from priboot.route_path import build_route_path
from priboot.town import Town
from priboot.traffic import DENSITIES

FORMAT = "priboot-routes"
VERSION = 1
TURN_DIRECTIONS = ("l", "r", "L", "R")


@dataclass(frozen=True)
class Route:
    id: str
    town: str
    edges: tuple[str, ...]
    start_offset_m: float = 5.0
    density: str = "regular"
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.id:
            raise PribootError("a route needs a non-empty id")
        if not self.edges:
            raise PribootError(f"route {self.id!r}: the edge list is empty")
        if self.density not in DENSITIES:
            raise PribootError(f"route {self.id!r}: unknown density {self.density!r}; known: {', '.join(DENSITIES)}")
        if self.start_offset_m < 0:
            raise PribootError(f"route {self.id!r}: start_offset_m must be >= 0")


def validate_route(town: Town, route: Route) -> None:
    """Every edge exists and carries cars, and each edge connects to the next."""
    for edge in route.edges:
        if edge not in town.edge_function:
            raise PribootError(f"route {route.id!r}: edge {edge!r} is not in town {town.name!r}")
        if edge not in town.vehicle_edges_set:
            raise PribootError(f"route {route.id!r}: edge {edge!r} carries no cars")
    for a, b in zip(route.edges, route.edges[1:], strict=False):
        if b not in town.successors.get(a, {}):
            raise PribootError(f"route {route.id!r}: broken link, edge {a!r} does not connect to {b!r}")


def route_to_dict(route: Route) -> dict:
    return {**asdict(route), "edges": list(route.edges)}


def save_routes(routes: list[Route], path: Path) -> None:
    from logs.atomic import write_atomically

    data = {"format": FORMAT, "version": VERSION, "routes": [route_to_dict(r) for r in routes]}
    write_atomically(Path(path), (json.dumps(data, indent=1) + "\n").encode())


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
    if data.get("version") != VERSION:
        raise PribootError(
            f"route file {path}: unsupported version {data.get('version')!r} (this priboot reads {VERSION})"
        )
    routes: list[Route] = []
    known = {"id", "town", "edges", "start_offset_m", "density", "seed"}
    for i, item in enumerate(data.get("routes", [])):
        if not isinstance(item, dict):
            raise PribootError(f"route file {path}: route #{i} is not an object")
        unknown = set(item) - known
        if unknown:
            raise PribootError(f"route file {path}: route #{i} has unknown key(s) {sorted(unknown)}")
        try:
            routes.append(
                Route(
                    id=str(item["id"]),
                    town=str(item["town"]),
                    edges=tuple(str(e) for e in item["edges"]),
                    start_offset_m=float(item.get("start_offset_m", 5.0)),
                    density=str(item.get("density", "regular")),
                    seed=int(item.get("seed", 0)),
                )
            )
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
    min_length_m: float = 400.0,
    seed: int = 0,
    density: str = "regular",
    min_turns: int = 1,
    max_tries: int = 2000,
) -> list[Route]:
    """Random walks over the car network: no U-turns, no edge twice, at least `min_turns`
    left or right turns at junctions, at least `min_length_m` long."""
    if count < 1:
        raise PribootError(f"route count must be >= 1, got {count}")
    if density not in DENSITIES:
        raise PribootError(f"unknown density {density!r}; known: {', '.join(DENSITIES)}")
    rng = np.random.default_rng(seed)
    edges = sorted(town.vehicle_edges_set)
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
                start_offset_m=5.0,
                density=density,
                seed=int(rng.integers(0, 2**31 - 1)),
            )
        )
    if len(routes) < count:
        raise PribootError(
            f"could only sample {len(routes)} of {count} routes of >= {min_length_m:.0f} m in town {town.name!r}; "
            "try a shorter --min-length-m"
        )
    return routes
