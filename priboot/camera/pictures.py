"""Pictures of the camera: labels in colour beside depth, at a pose or over a log (a video)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from logs.frame import Actors, EgoState, Frame, RouteProgress, SignalLinks
from logs.mcap_log import LogReader
from priboot.bev.video import render_log_with
from priboot.camera.config import CameraConfig
from priboot.camera.render import CameraImage, SemanticCamera
from priboot.map.log_town import town_for_log
from priboot.map.town import Town

SCALE = 2  # each camera pixel drawn 2 x 2


def camera_picture(image: CameraImage, max_depth_m: float) -> np.ndarray:
    """(H*2, W*4, 3) BGR: the labels in colour, and the depth (near bright, far dark) beside."""
    colour = image.colour()[..., ::-1]
    near = (255 * (1.0 - np.clip(image.depth_m / max_depth_m, 0.0, 1.0)) ** 2).astype(np.uint8)
    depth = cv2.applyColorMap(near, cv2.COLORMAP_INFERNO)
    both = np.hstack([colour, depth])
    return cv2.resize(both, (both.shape[1] * SCALE, both.shape[0] * SCALE), interpolation=cv2.INTER_NEAREST)


def pose_camera_picture(town: Town, config: CameraConfig, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """What the camera sees of the town from an ego centred at a pose (no traffic)."""
    ego = EgoState(x_m, y_m, yaw_rad, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9)
    frame = Frame(0, 0.0, ego, Actors.empty(), SignalLinks.empty(), RouteProgress(0.0, 0.0, 0.0))
    return camera_picture(SemanticCamera(town, config).render(frame), config.max_range_m)


def render_camera_log(log: Path, config: CameraConfig, video: Path | None = None, png_dir: Path | None = None,
                      every: int = 1, overwrite: bool = False) -> int:  # fmt: skip
    """A video (and/or every Nth frame as PNG) of what the camera sees along a log's drive."""

    def pictures(reader: LogReader) -> Callable[[Frame], np.ndarray]:
        camera = SemanticCamera(town_for_log(reader.metadata, reader.path), config)
        return lambda frame: camera_picture(camera.render(frame), config.max_range_m)

    return render_log_with(log, pictures, video, png_dir, every, overwrite)
