"""What a person reads after scoring: a table of routes and a map of each town with the routes
driven and their infractions marked."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from logs.errors import PribootError
from logs.outputs import PNG, claim_output
from metrics.events import InfractionKind as K
from metrics.results import ScoredRoute
from priboot.map.town import Town
from priboot.report.png import write_png
from priboot.report.table import format_table
from priboot.report.townmap import Legend, draw_town, with_legend_panel

SHORT_NAMES = {
    K.COLLISION_PEDESTRIAN: "ped",
    K.COLLISION_VEHICLE: "veh",
    K.COLLISION_LAYOUT: "layout",
    K.RED_LIGHT: "red",
    K.STOP_SIGN: "stop",
    K.OUTSIDE_ROUTE_LANES: "outside",
    K.MIN_SPEED: "minspeed",
    K.YIELD_EMERGENCY_VEHICLE: "ev",
    K.SCENARIO_TIMEOUT: "scenario",
    K.ROUTE_DEVIATION: "dev",
    K.VEHICLE_BLOCKED: "blocked",
    K.ROUTE_TIMEOUT: "timeout",
}
# BGR marker colours, one per kind
KIND_COLOURS = {
    K.COLLISION_PEDESTRIAN: (60, 60, 255),
    K.COLLISION_VEHICLE: (0, 140, 255),
    K.COLLISION_LAYOUT: (0, 220, 255),
    K.RED_LIGHT: (180, 0, 220),
    K.STOP_SIGN: (255, 80, 200),
    K.OUTSIDE_ROUTE_LANES: (255, 255, 0),
    K.MIN_SPEED: (200, 200, 200),
    K.YIELD_EMERGENCY_VEHICLE: (255, 120, 0),
    K.SCENARIO_TIMEOUT: (120, 120, 120),
    K.ROUTE_DEVIATION: (0, 0, 180),
    K.VEHICLE_BLOCKED: (0, 0, 120),
    K.ROUTE_TIMEOUT: (90, 0, 90),
}
ROUTE_COLOURS = [(255, 190, 80), (120, 255, 120), (255, 120, 255), (80, 220, 255), (255, 255, 140), (160, 160, 255)]


def _infraction_summary(record: dict[str, Any]) -> str:
    counts = [(SHORT_NAMES[k], len(record["infractions"].get(k.value, []))) for k in K]
    outside = [e for e in record["events"] if e["kind"] == K.OUTSIDE_ROUTE_LANES.value and e["scored"]]
    parts = [f"{n} {name}" for name, n in counts if n and name != "outside"]
    if outside:
        parts.append(f"outside {sum(e['percentage'] for e in outside):.1f}%")
    return ", ".join(parts) or "-"


def results_table(document: dict[str, Any]) -> str:
    """Per route: completion, penalty, DS, IRS, infractions and status; then the means."""
    records = document["_checkpoint"]["records"]
    rows = [
        [r["route_id"], r.get("priboot_route_id", ""), r.get("town_name", ""), f"{r['meta']['route_length']:.0f}",
         f"{r['scores']['score_route']:.1f}", f"{r['scores']['score_penalty']:.3f}",
         f"{r['scores']['score_composed']:.1f}", f"{r.get('irs', 0.0):.1f}", _infraction_summary(r), r["status"]]
        for r in records
    ]  # fmt: skip
    overall = document["_checkpoint"]["global_record"]
    means = overall["scores_mean"]
    rows.append(
        ["mean", f"{len(records)} routes", "", f"{overall['meta']['total_length']:.0f}", f"{means['score_route']:.1f}",
         f"{means['score_penalty']:.3f}", f"{means['score_composed']:.1f}", f"{overall['irs_mean']:.1f}",
         f"{overall['km_driven']:.2f} km driven", overall["status"]]
    )  # fmt: skip
    headers = ["record", "route", "town", "length_m", "RC", "penalty", "DS", "IRS", "infractions", "status"]
    rules = document.get("priboot", {})
    footer = f"rules {rules.get('rules', '?')}, IRS lambda {rules.get('irs_lambda', '?')}"
    return format_table(headers, rows) + "\n" + footer


def draw_scored_routes(town: Town, scored: Sequence[tuple[str, ScoredRoute]]) -> np.ndarray:
    """The town with each route (thin: planned, thick: driven) and its infractions marked."""
    image, canvas = draw_town(town)
    image = (image.astype(np.float32) * 0.5).astype(np.uint8)  # a dimmed map, so routes and marks stand out
    ppm = canvas.pixels_per_m
    kinds_seen: set[K] = set()
    for i, (label, item) in enumerate(scored):
        colour = ROUTE_COLOURS[i % len(ROUTE_COLOURS)]
        outcome = item.outcome
        cv2.polylines(image, [canvas.int_px(outcome.route_m)], False, colour, 1, cv2.LINE_AA, 4)
        if len(outcome.trajectory_m) >= 2:
            cv2.polylines(image, [canvas.int_px(outcome.trajectory_m)], False, colour, max(2, int(ppm)), cv2.LINE_AA, 4)
        start = tuple(int(v) for v in canvas.pixel_from_world(outcome.route_m[0]))
        cv2.circle(image, start, max(4, int(2 * ppm)), colour, -1, cv2.LINE_AA)
        cv2.putText(image, label, (start[0] + 6, start[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
        for event in outcome.events:
            if event.kind is K.MIN_SPEED:
                continue  # a judgement over a stretch, not a place
            kinds_seen.add(event.kind)
            cx, cy = (int(v) for v in canvas.pixel_from_world(np.array([event.x_m, event.y_m])))
            half = max(8, int(4 * ppm))
            diamond = np.array([[cx, cy - half], [cx + half, cy], [cx, cy + half], [cx - half, cy]], np.int32)
            cv2.fillPoly(image, [diamond], KIND_COLOURS[event.kind], cv2.LINE_AA)
            cv2.polylines(image, [diamond], True, (255, 255, 255), 1, cv2.LINE_AA)
    entries = [(f"{label}: {item.outcome.route_id}", ROUTE_COLOURS[i % len(ROUTE_COLOURS)]) for i, (label, item) in
               enumerate(scored)]  # fmt: skip
    legends: list[Legend] = [(f"{town.name}: {len(scored)} routes (thin planned, thick driven)", entries)]
    marks = [(kind.value, KIND_COLOURS[kind]) for kind in K if kind in kinds_seen]
    if marks:
        legends.append(("infractions", marks))
    return with_legend_panel(image, legends)


def write_route_plots(
    path: Path, scored: Sequence[ScoredRoute], towns: dict[str, Town], overwrite: bool = False
) -> list[Path]:
    """One PNG per town: `path` itself for a single town, else `<stem>-<town><suffix>`; each
    under the one overwrite policy (`logs.outputs`)."""
    by_town: dict[str, list[tuple[str, ScoredRoute]]] = {}
    for i, item in enumerate(scored):
        by_town.setdefault(item.outcome.town, []).append((str(i), item))
    written = []
    for name, items in by_town.items():
        town = next((t for t in towns.values() if t.name == name), None)
        if town is None:
            raise PribootError(f"no map loaded for town {name!r}")
        target = path if len(by_town) == 1 else path.with_name(f"{path.stem}-{name}{path.suffix or '.png'}")
        claim_output(target, PNG, overwrite, option="--plot")
        write_png(target, draw_scored_routes(town, items))
        written.append(target)
    return written
