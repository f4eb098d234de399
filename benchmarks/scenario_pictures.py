"""Pictures of each scenario kind for the README: the labeller drives a route holding one
scenario of the kind, and three BEV frames of its log around the moment the ego came nearest
the scenario's actors (OFFSETS_S from it) make the kind's row of docs/scenarios.png (two kinds a
row).

    python benchmarks/scenario_pictures.py [--out docs/scenarios.png]
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from logs.mcap_log import LogReader
from priboot.bev.config import preset
from priboot.bev.video import drive_for_log
from priboot.bev.visual import composite
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.scenarios import KINDS, SCENARIO_KINDS
from priboot.scenarios.spec import kind_spec
from priboot.sim.agents import make_agent
from priboot.sim.recorder import record_drive
from priboot.sim.routes import sample_routes

TILE_PX = 240
# the grid's roads have few stretches with two lanes the same way
TOWN_FOR = {"StaticCutIn": ("arterial", 250.0), "YieldToEmergencyVehicle": ("random", 400.0)}
OFFSETS_S = (-2.5, -1.0, 0.5)
# kinds whose moment is when their actor starts to move, not when it is nearest (a parked car
# pulling out is nearest while the ego follows it), and how long after it
FROM_FIRST_MOVE = {"ParkingExit": 2.0}


def kind_row(kind: str, folder: Path) -> np.ndarray:
    name, length_m = TOWN_FOR.get(kind, ("grid", 250.0))
    town = Town.load(name)
    for route in sample_routes(town, 12, min_length_m=length_m, seed=7, density="empty"):
        path = build_route_path(town, route.edges, route.start_offset_m)
        points = KINDS[kind].trigger_points(town, path, KINDS[kind].parse_params({}))
        if points:
            break
    else:
        raise SystemExit(f"no route with room for {kind}")
    route = replace(route, scenarios=(kind_spec(kind, points[len(points) // 2]),))
    log = folder / f"{kind}.mcap"
    record_drive(town, route, make_agent("labeller"), log)
    nearest_s, nearest_m = 0.0, np.inf
    with LogReader(log) as reader:
        for frame in reader:
            ours = [i for i, a in enumerate(frame.actors.ids.tolist()) if a.startswith("scenario")]
            if ours and kind in FROM_FIRST_MOVE:
                if float(np.hypot(*frame.actors.velocity_mps[ours[0]])) > 0.5:
                    nearest_s = frame.time_s + FROM_FIRST_MOVE[kind]
                    break
            elif ours:
                gap = float(np.min(np.hypot(*(frame.actors.pose[ours, :2] - [frame.ego.x_m, frame.ego.y_m]).T)))
                if gap < nearest_m:
                    nearest_s, nearest_m = frame.time_s, gap
    wanted = [nearest_s + offset for offset in OFFSETS_S]
    config = preset("default")
    tiles: list[np.ndarray] = []
    with LogReader(log) as reader:
        drive = drive_for_log(reader, config)
        for frame in reader:
            picture = drive.push(frame)
            if len(tiles) < len(wanted) and frame.time_s >= wanted[len(tiles)]:
                tile = cv2.resize(composite(picture, config), (TILE_PX, TILE_PX), interpolation=cv2.INTER_NEAREST)
                label = f"t={frame.time_s:.1f} s  {frame.ego.speed_mps:.1f} m/s"
                cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
                tiles.append(tile)
    while len(tiles) < len(wanted):
        tiles.append(np.zeros((TILE_PX, TILE_PX, 3), np.uint8))
    caption = np.zeros((22, TILE_PX * len(tiles), 3), np.uint8)
    cv2.putText(caption, kind, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    return np.vstack([caption, np.hstack(tiles)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/scenarios.png"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        rows = [kind_row(kind.name, Path(folder)) for kind in SCENARIO_KINDS]
    # two kinds side by side (a gap between them), so the picture stays as wide as it is tall
    gap = np.zeros((rows[0].shape[0], 8, 3), np.uint8)
    blank = np.zeros_like(rows[0])
    pairs = [np.hstack([rows[i], gap, rows[i + 1] if i + 1 < len(rows) else blank]) for i in range(0, len(rows), 2)]
    cv2.imwrite(str(args.out), np.vstack(pairs))
    print(f"wrote {args.out}: {len(rows)} kinds")


if __name__ == "__main__":
    main()
