"""BEV frames/s on one core, static cache warm, beside a naive renderer in the same run.

    python benchmarks/bev_render.py [--town grid] [--density regular]

Frames come from a human-style log recorded at the density (SUMO time not counted). The naive
baseline draws every static polygon of the town into each frame (transform all lane, junction,
sidewalk and crossing polygons into the ego's view, fill them), then the same dynamic layers:
what the static-layer cache saves. Static cache memory is printed per preset.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from logs.mcap_log import read_log
from priboot.bev import BevRenderer, preset
from priboot.bev.config import STATIC_KINDS
from priboot.bev.polygon_fill import fill_polygons
from priboot.map.route_path import build_route_path
from priboot.map.town import Town, lane_polygon
from priboot.sim.recorder import profile_for, record_route
from priboot.sim.routes import sample_routes


def naive_static_polygons(town: Town) -> list[tuple[str, list[np.ndarray]]]:
    layers = town.drivable_layers()
    lanes = list(town.lanes.values())
    return [
        ("drivable", [*layers.fill, *layers.fill_after]),
        ("sidewalks", [ln.shape_m for ln in lanes if ln.function == "walkingarea" and len(ln.shape_m) >= 3]
         + [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_sidewalk]),
        ("crossings", [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.function == "crossing"]),
        ("lane_markings", [m for m, _ in town.lane_markings()]),
    ]  # fmt: skip


def naive_render(renderer: BevRenderer, polygons, frame) -> np.ndarray:
    """Redraw every static polygon per frame, then the dynamic layers as the real renderer does."""
    pose = (frame.ego.x_m, frame.ego.y_m, frame.ego.yaw_rad)
    m = renderer.raster_from_world(pose)
    raster = renderer.render(frame)  # dynamic layers (its cached static part is overwritten below)
    names = renderer.config.channel_names
    for kind, polys in polygons:
        if kind not in names:
            continue
        plane = raster[names.index(kind)]
        plane[:] = 0
        px = [np.round((p @ m[:, :2].T + m[:, 2]) * 16).astype(np.int32) for p in polys]
        if kind == "lane_markings":
            cv2.polylines(plane, px, False, 255, 1, cv2.LINE_8, 4)
        else:
            fill_polygons(plane, px, 255, 4)
    return raster


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--density", default="regular")
    args = parser.parse_args()
    town = Town.load(args.town)
    route = sample_routes(town, 1, min_length_m=800.0, seed=31, density=args.density)[0]
    with tempfile.TemporaryDirectory() as tmp:
        log = record_route(town, route, profile_for(31, 0), Path(tmp) / "drive.mcap")
        meta, frames = read_log(log.path)
    path = build_route_path(town, route.edges, route.start_offset_m)
    polygons = naive_static_polygons(town)
    n_static = sum(len(p) for _, p in polygons)
    actors = np.mean([len(f.actors) for f in frames])
    print(f"town {town.name}, density {args.density}, {len(frames)} frames, {actors:.1f} actors per frame")
    print(f"the naive renderer redraws {n_static} static polygons per frame")
    print(
        f"{'preset':<8} {'channels':>8} {'frames/s':>9} {'naive frames/s':>15} {'speed-up':>9} {'static cache MB':>16}"
    )
    for name in ("default", "roach", "priboot"):
        config = preset(name)
        renderer = BevRenderer(town, config)
        drive = renderer.start_drive(path)
        for f in frames[:20]:
            drive.push(f)
        drive = renderer.start_drive(path)
        t0 = time.perf_counter()
        for f in frames:
            drive.push(f)
        rate = len(frames) / (time.perf_counter() - t0)
        sample = frames[:: max(1, len(frames) // 60)]
        t0 = time.perf_counter()
        for f in sample:
            naive_render(renderer, polygons, f)
        naive = len(sample) / (time.perf_counter() - t0)
        mb = renderer.static.memory_bytes / 1e6
        static = sum(c.kind in STATIC_KINDS for c in config.channels)
        print(f"{name:<8} {len(config.channels):>8} {rate:>9.0f} {naive:>15.0f} {rate / naive:>8.1f}x {mb:>16.1f}"
              f"   ({static} static planes)")  # fmt: skip


if __name__ == "__main__":
    main()
