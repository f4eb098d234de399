"""Results files that CARLA Leaderboard 2.0 tooling reads, with priboot's additions.

Layout (the leaderboard's keys, so its statistics and merge scripts read the file):

    {"_checkpoint": {"global_record": {...}, "progress": [done, total], "records": [...]},
     "entry_status": "Finished", "eligible": true, "sensors": [], "values": [...], "labels": [...],
     "priboot": {"version": ..., "rules": "lb2", "irs_lambda": 1.0}}

Each record: `index`, `route_id` ("RouteScenario_<index>_rep<repetition>", the form the
leaderboard's sort and merge tools parse), `status` ("Perfect", "Completed" or
"Failed - <reason>"), `num_infractions`, `infractions` (message lists under the leaderboard's
names), `scores` (`score_route` 0-100, `score_penalty` 0-1, `score_composed` their product),
`meta` (`route_length` m, `duration_game` s, `duration_system` s), `town_name`; and priboot's
`priboot_route_id`, `save_name` (the log), `irs`, `infractions_per_km`, `rules` and `events`
(the typed events: kind, time, position, other actor, description, scored or not).
The global record follows the leaderboard: score means and standard deviations, infractions
per km driven (km = route length x score_route / 100; outside_route_lanes in km driven
outside), plus `irs_mean`.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.json_file import json_kind, read_json
from metrics.events import InfractionKind
from metrics.monitor import RouteOutcome
from metrics.rules import RuleSet
from metrics.scores import MIN_KM, RouteScore, score_route, scored_events

ROUND_DIGITS = 3
ROUND_SCORE_DIGITS = 6
LABELS = (
    ("Avg. driving score", None),
    ("Avg. route completion", None),
    ("Avg. infraction penalty", None),
    ("Collisions with pedestrians", InfractionKind.COLLISION_PEDESTRIAN),
    ("Collisions with vehicles", InfractionKind.COLLISION_VEHICLE),
    ("Collisions with layout", InfractionKind.COLLISION_LAYOUT),
    ("Red lights infractions", InfractionKind.RED_LIGHT),
    ("Stop sign infractions", InfractionKind.STOP_SIGN),
    ("Off-road infractions", InfractionKind.OUTSIDE_ROUTE_LANES),
    ("Route deviations", InfractionKind.ROUTE_DEVIATION),
    ("Route timeouts", InfractionKind.ROUTE_TIMEOUT),
    ("Agent blocked", InfractionKind.VEHICLE_BLOCKED),
    ("Yield emergency vehicles infractions", InfractionKind.YIELD_EMERGENCY_VEHICLE),
    ("Scenario timeouts", InfractionKind.SCENARIO_TIMEOUT),
    ("Min speed infractions", InfractionKind.MIN_SPEED),
)


@dataclass(frozen=True)
class ScoredRoute:
    outcome: RouteOutcome
    score: RouteScore
    duration_system_s: float = 0.0
    save_name: str = ""  # the log the route was scored from, if any
    agent: str = ""  # who drove, when known


_REPETITION = re.compile(r"^(?P<route>.+)_rep(?P<k>\d+)$")  # a repeated drive (priboot.benchmark.repetitions)


def route_scenario_ids(route_ids: Sequence[str]) -> list[str]:
    """Leaderboard ids: RouteScenario_<route's index>_rep<repetition>. A route id `X_rep<k>` is
    repetition k of route X (the index of X's first record); any other id is its own route,
    repeated as often as it appears."""
    index_of: dict[str, int] = {}
    seen: dict[str, int] = {}
    ids = []
    for i, route_id in enumerate(route_ids):
        match = _REPETITION.match(route_id)
        if match is not None:
            index = index_of.setdefault(match["route"], i)
            ids.append(f"RouteScenario_{index}_rep{int(match['k'])}")
            continue
        rep = seen.get(route_id, 0)
        seen[route_id] = rep + 1
        ids.append(f"RouteScenario_{i}_rep{rep}")
    return ids


def route_record(index: int, scenario_id: str, scored: ScoredRoute, rules: RuleSet) -> dict[str, Any]:
    outcome, score = scored.outcome, scored.score
    counted = scored_events(outcome.events, rules)
    infractions: dict[str, list[str]] = {k.value: [] for k in InfractionKind}
    for event in counted:
        infractions[event.kind.value].append(event.leaderboard_message())
    num = sum(len(v) for v in infractions.values())
    if outcome.completed:
        status = "Completed" if num else "Perfect"
    else:
        status = f"Failed - {outcome.failure_reason}" if outcome.failure_reason else "Failed"
    return {
        "index": index,
        "route_id": scenario_id,
        "status": status,
        "num_infractions": num,
        "infractions": infractions,
        "scores": {
            "score_route": round(score.route_completion_pct, ROUND_SCORE_DIGITS),
            "score_penalty": round(score.penalty, ROUND_SCORE_DIGITS),
            "score_composed": round(score.driving_score, ROUND_SCORE_DIGITS),
        },
        "meta": {
            "route_length": round(outcome.route_length_m, ROUND_DIGITS),
            "duration_game": round(outcome.duration_game_s, ROUND_DIGITS),
            "duration_system": round(scored.duration_system_s, ROUND_DIGITS),
        },
        "town_name": outcome.town,
        "scenario_name": "",
        "weather_id": 0,
        "save_name": scored.save_name,
        "priboot_route_id": outcome.route_id,
        "irs": round(score.infraction_rate_score, ROUND_SCORE_DIGITS),
        "km_driven": round(score.km_driven, 6),
        "infractions_per_km": {k: round(v, ROUND_DIGITS) for k, v in score.infractions_per_km.items()},
        "rules": rules.name,
        "events": [{**e.to_dict(), "scored": e.kind in rules.scored} for e in outcome.events],
    }


def _outside_km(record: dict[str, Any]) -> float:
    return (
        sum(
            e["distance_m"] or 0.0
            for e in record["events"]
            if e["kind"] == InfractionKind.OUTSIDE_ROUTE_LANES.value and e["scored"]
        )
        / 1000.0
    )


def global_record(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    n = len(records)
    keys = ("score_composed", "score_route", "score_penalty")
    means = {k: sum(r["scores"][k] for r in records) / n if n else 0.0 for k in keys}
    stds = {
        k: 0.0 if n < 2 else math.sqrt(sum((r["scores"][k] - means[k]) ** 2 for r in records) / (n - 1)) for k in keys
    }
    km = max(sum(r["meta"]["route_length"] / 1000.0 * r["scores"]["score_route"] / 100.0 for r in records), MIN_KM)
    per_km: dict[str, float] = {}
    for kind in InfractionKind:
        if kind is InfractionKind.OUTSIDE_ROUTE_LANES:
            per_km[kind.value] = round(sum(_outside_km(r) for r in records), ROUND_DIGITS)
        else:
            per_km[kind.value] = round(sum(len(r["infractions"][kind.value]) for r in records) / km, ROUND_DIGITS)
    status = "Perfect"
    exceptions = []
    for r in records:
        if r["status"].startswith("Failed"):
            status = "Failed"
            exceptions.append([r["route_id"], r["index"], r["status"]])
        elif status == "Perfect" and r["status"] != "Perfect":
            status = r["status"]
    return {
        "index": -1,
        "route_id": -1,
        "status": status,
        "infractions": per_km,
        "scores_mean": {k: round(v, ROUND_SCORE_DIGITS) for k, v in means.items()},
        "scores_std_dev": {k: round(v, ROUND_DIGITS) for k, v in stds.items()},
        "meta": {
            "total_length": round(sum(r["meta"]["route_length"] for r in records), ROUND_DIGITS),
            "duration_game": round(sum(r["meta"]["duration_game"] for r in records), ROUND_DIGITS),
            "duration_system": round(sum(r["meta"]["duration_system"] for r in records), ROUND_DIGITS),
            "exceptions": exceptions,
        },
        "irs_mean": round(sum(r["irs"] for r in records) / n, ROUND_SCORE_DIGITS) if n else 0.0,
        "km_driven": round(km, 6),
    }


def results_document(
    scored: Sequence[ScoredRoute],
    rules: RuleSet,
    irs_lambda: float,
    run: dict[str, Any] | None = None,
    sensors: Sequence[str] = (),
) -> dict[str, Any]:
    """`run` describes the run (agent, checkpoint, safety overrides) in the `priboot` block;
    `sensors`, what the agent observed (the leaderboard's merge tools mark a file without any
    invalid)."""
    from priboot import __version__

    ids = route_scenario_ids([s.outcome.route_id for s in scored])
    records = [route_record(i, ids[i], s, rules) for i, s in enumerate(scored)]
    overall = global_record(records)
    values = [
        str(overall["scores_mean"]["score_composed"]),
        str(overall["scores_mean"]["score_route"]),
        str(overall["scores_mean"]["score_penalty"]),
    ] + [str(overall["infractions"][kind.value]) for _, kind in LABELS if kind is not None]
    return {
        "_checkpoint": {"global_record": overall, "progress": [len(records), len(records)], "records": records},
        "entry_status": "Finished",
        "eligible": True,
        "sensors": list(sensors),
        "values": values,
        "labels": [label for label, _ in LABELS],
        "priboot": {"version": __version__, "rules": rules.name, "irs_lambda": irs_lambda, **(run or {})},
    }


def write_results(
    path: Path,
    scored: Sequence[ScoredRoute],
    rules: RuleSet,
    irs_lambda: float,
    run: dict[str, Any] | None = None,
    sensors: Sequence[str] = (),
    keep_from: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write the results of `scored`; `keep_from` (an earlier document of the same rules) adds
    its records whose logs (save_name) these do not score again, first: a directory's results
    file then covers every log recorded into it (`priboot logs record`, run once per town)."""
    document = results_document(scored, rules, irs_lambda, run, sensors)
    if keep_from is not None:
        document = _with_earlier_records(document, keep_from)
    write_atomically(Path(path), (json.dumps(document, indent=2) + "\n").encode())
    return document


def _with_earlier_records(document: dict[str, Any], earlier: dict[str, Any]) -> dict[str, Any]:
    new = document["_checkpoint"]["records"]
    names = {r.get("save_name") for r in new}
    kept = [r for r in earlier["_checkpoint"]["records"] if r.get("save_name") not in names]
    records = [dict(r) for r in (*kept, *new)]
    ids = route_scenario_ids([r.get("priboot_route_id") or r["route_id"] for r in records])
    for i, record in enumerate(records):
        record["index"], record["route_id"] = i, ids[i]
    overall = global_record(records)
    document["_checkpoint"] = {"global_record": overall, "progress": [len(records), len(records)], "records": records}
    document["values"] = [str(overall["scores_mean"][k]) for k in ("score_composed", "score_route", "score_penalty")]
    document["values"] += [str(overall["infractions"][kind.value]) for _, kind in LABELS if kind is not None]
    return document


def _is_results_document(document: Any) -> bool:
    checkpoint = document.get("_checkpoint") if isinstance(document, dict) else None
    return isinstance(checkpoint, dict) and isinstance(checkpoint.get("records"), list)


def read_results(path: Path | str) -> dict[str, Any]:
    path = Path(path)
    document = read_json(path, "results file")
    if not _is_results_document(document):
        raise PribootError(f"results file {path} is not a leaderboard results file (no _checkpoint.records)")
    return document


RESULTS = json_kind("a leaderboard results file (.json)", _is_results_document)


def score_outcome(
    outcome: RouteOutcome,
    rules: RuleSet,
    irs_lambda: float,
    duration_system_s: float = 0.0,
    save_name: str = "",
    agent: str = "",
) -> ScoredRoute:
    score = score_route(outcome.completion_pct, outcome.route_length_m, outcome.events, rules, irs_lambda)
    return ScoredRoute(outcome, score, duration_system_s, save_name, agent)
