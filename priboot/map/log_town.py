"""The map and route a log was recorded on: what replaying, rendering and exporting a log need."""

from __future__ import annotations

from pathlib import Path

from logs.errors import PribootError
from logs.mcap_log import LogMetadata, LogReader
from priboot.map.route_path import RoutePath, build_route_path
from priboot.map.town import Town, cached_town


def town_source(meta: LogMetadata) -> str:
    """The built-in town name or network path a log's route was recorded on."""
    return str(meta.route.get("town") or meta.town)


def log_town_source(path: Path) -> str:
    with LogReader(path) as reader:
        return town_source(reader.metadata)


def town_for_log(meta: LogMetadata, path: Path, towns: dict[str, Town] | None = None) -> Town:
    """The log's town, checked against the network hash it was recorded on. `towns` caches
    loaded towns by the name or path the route gives."""
    source = town_source(meta)
    towns = towns if towns is not None else {}
    town = cached_town(towns, source)
    if town.network_hash != meta.network_hash:
        raise PribootError(
            f"{path}: recorded on another version of town {meta.town!r} than {town.path} (network hash differs)"
        )
    return town


def route_edges(meta: LogMetadata, path: Path) -> tuple[tuple[str, ...], float]:
    """The log's route edges and start offset (metres)."""
    try:
        edges = tuple(str(e) for e in meta.route["edges"])
        start_m = float(meta.route.get("start_offset_m", 0.0))
    except (KeyError, TypeError, ValueError) as exc:
        raise PribootError(f"{path}: the log's route record is incomplete ({exc})") from None
    if not edges:
        raise PribootError(f"{path}: the log's route has no edges")
    return edges, start_m


def route_path_for_log(town: Town, meta: LogMetadata, path: Path) -> RoutePath:
    """The log's route in `town`: its edges there, one after another, its start on the first."""
    edges, start_m = route_edges(meta, path)
    unknown = [e for e in edges if e not in town.edge_lanes]
    if unknown:
        raise PribootError(f"{path}: the log's route names edge {unknown[0]!r}, which town {town.name!r} does not have")
    broken = [(a, b) for a, b in zip(edges, edges[1:], strict=False) if b not in town.successors.get(a, {})]
    if broken:
        a, b = broken[0]
        raise PribootError(f"{path}: the log's route is broken: edge {a!r} does not lead to {b!r}")
    first_m = town.lanes[town.edge_lanes[edges[0]][0]].length_m
    if not 0.0 <= start_m < first_m:
        raise PribootError(f"{path}: the log's route starts {start_m:g} m along its first edge, which is "
                           f"{first_m:.1f} m long")  # fmt: skip
    return build_route_path(town, edges, start_m)
