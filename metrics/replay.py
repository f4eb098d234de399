"""Score a recorded drive from its log: the same RouteMonitor as a live drive, fed the logged Frames."""

from __future__ import annotations

import time
from pathlib import Path

from logs.errors import PribootError
from logs.mcap_log import LogReader
from metrics.monitor import RouteMonitor
from metrics.results import ScoredRoute, score_outcome
from metrics.rules import RuleSet
from priboot.route_path import build_route_path
from priboot.town import Town


def score_log(path: Path | str, rules: RuleSet, irs_lambda: float, towns: dict[str, Town] | None = None) -> ScoredRoute:
    """Replay one log through the detectors. `towns` caches loaded towns by their source name."""
    path = Path(path)
    towns = towns if towns is not None else {}
    started = time.perf_counter()
    with LogReader(path) as reader:
        meta = reader.metadata
        route = meta.route
        try:
            source, edges, start_m = str(route["town"]), tuple(route["edges"]), float(route["start_offset_m"])
            route_id = str(route["id"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PribootError(f"{path}: the log's route record is incomplete ({exc})") from None
        town = towns.get(source) or towns.setdefault(source, Town.load(source))
        if town.network_hash != meta.network_hash:
            raise PribootError(
                f"{path}: recorded on a different network than {town.path} (network hash differs); "
                "score it against the network it was recorded on"
            )
        monitor = RouteMonitor(town, build_route_path(town, edges, start_m), route_id, edges)
        for frame in reader.frames():
            monitor.update(frame)
            if monitor.ended:
                break
    outcome = monitor.finish()
    return score_outcome(outcome, rules, irs_lambda, time.perf_counter() - started, path.name)
