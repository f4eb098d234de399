"""The semantic camera's and the range scan's speed, and the README's picture of the camera beside
the BEV at the same moment.

SUMO's driver drives a route in dense traffic; every Frame is kept, then the camera (default
256 x 128, 100 deg) and the range scan (360 beams) draw each one on this process's one thread,
after one warm-up pass. Prints frames/s; with --picture writes docs/camera.png: the BEV, the
camera's labels and its depth at the frame with the most actors ahead (and a traffic light in view).

    python benchmarks/camera.py [--town grid] [--repeat 3] [--picture docs/camera.png]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from logs.frame import Frame
from priboot.bev.config import preset
from priboot.bev.render import BevRenderer
from priboot.bev.visual import colourise
from priboot.camera.config import CameraConfig, Semantic
from priboot.camera.lidar import RangeScanner
from priboot.camera.pictures import camera_picture
from priboot.camera.render import SemanticCamera
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.sim.agents import make_agent
from priboot.sim.routes import sample_routes
from priboot.sim.runner import drive_route


def per_second(draw: Callable[[Frame], object], frames: list[Frame], repeat: int) -> float:
    for frame in frames:  # warm-up: caches, OpenCV's first calls
        draw(frame)
    started = time.perf_counter()
    for _ in range(repeat):
        for frame in frames:
            draw(frame)
    return repeat * len(frames) / (time.perf_counter() - started)


def actors_in_view(frame: Frame, reach_m: float = 40.0) -> int:
    """How many actors lie ahead within reach and inside a 90 deg cone (the picture's moment)."""
    a, ego = frame.actors, frame.ego
    if not len(a):
        return 0
    dx, dy = a.pose[:, 0] - ego.x_m, a.pose[:, 1] - ego.y_m
    c, s = np.cos(ego.yaw_rad), np.sin(ego.yaw_rad)
    ahead, left = c * dx + s * dy, -s * dx + c * dy
    return int(np.sum((ahead > 3.0) & (ahead < reach_m) & (np.abs(left) < ahead)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--picture", type=Path, default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    town = Town.load(args.town)
    route = sample_routes(town, 1, 400.0, 11, "dense")[0]
    frames: list = []
    drive_route(town, route, make_agent("autopilot"), on_frame=frames.append)
    config = CameraConfig()
    camera, scanner = SemanticCamera(town, config), RangeScanner(town, config)
    actors = np.mean([len(f.actors) for f in frames])
    print(f"{len(frames)} frames of {route.id} ({args.town}, dense; {actors:.0f} actors a frame on average)")
    print(f"camera {config.width_px}x{config.height_px}, {config.fov_deg:g} deg: "
          f"{per_second(camera.render, frames, args.repeat):.0f} frames/s")  # fmt: skip
    print(f"range scan, {config.lidar_beams} beams: {per_second(scanner.scan, frames, args.repeat):.0f} scans/s")
    if args.picture is not None:
        heads = [Semantic.LIGHT_RED, Semantic.LIGHT_YELLOW, Semantic.LIGHT_GREEN, Semantic.LIGHT_OFF]
        lit = [int(np.isin(camera.render(f).labels, heads).any()) for f in frames]  # a light in view
        frame = frames[int(np.argmax([actors_in_view(f) + 10 * on for f, on in zip(frames, lit, strict=True)]))]
        bev_config = preset("default")
        path = build_route_path(town, route.edges, route.start_offset_m)
        bev = colourise(BevRenderer(town, bev_config).start_drive(path).render(frame), bev_config)
        cam = camera_picture(camera.render(frame), config.max_range_m)
        scale = bev.shape[0] / cam.shape[0]
        cam = cv2.resize(cam, (int(cam.shape[1] * scale), bev.shape[0]), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(args.picture), np.hstack([bev, np.zeros((bev.shape[0], 8, 3), np.uint8), cam]))
        print(f"wrote {args.picture} (t = {frame.time_s:.1f} s)")


if __name__ == "__main__":
    main()
