"""Score a recorded drive from its log: the same RouteMonitor as a live drive, fed the logged Frames."""

from __future__ import annotations

import time
from pathlib import Path

from logs.mcap_log import LogReader
from metrics.context import scenario_spans
from metrics.monitor import RouteMonitor
from metrics.results import ScoredRoute, score_outcome
from metrics.rules import RuleSet
from priboot.map.log_town import route_edges, route_path_for_log, town_for_log
from priboot.map.town import Town


def score_log(path: Path | str, rules: RuleSet, irs_lambda: float, towns: dict[str, Town] | None = None) -> ScoredRoute:
    """Replay one log through the detectors. `towns` caches loaded towns by their source name."""
    path = Path(path)
    started = time.perf_counter()
    with LogReader(path) as reader:
        meta = reader.metadata
        town = town_for_log(meta, path, towns)
        edges, _ = route_edges(meta, path)
        monitor = RouteMonitor(
            town,
            route_path_for_log(town, meta, path),
            str(meta.route.get("id", path.stem)),
            edges,
            rules.min_speed_reference,
            scenario_spans(meta.route),
        )
        for frame in reader.frames():
            monitor.update(frame)
            if monitor.ended:
                break
    outcome = monitor.finish()
    return score_outcome(outcome, rules, irs_lambda, time.perf_counter() - started, path.name, meta.agent)
