"""Colour pictures of BEV rasters, with a legend: what people watch to see what the expert sees."""

from __future__ import annotations

import cv2
import numpy as np

from priboot.bev.config import BROKEN_MARKING, BevConfig

# BGR; painted in this order, later kinds on top
KIND_COLOURS: dict[str, tuple[int, int, int]] = {
    "drivable": (90, 90, 90),
    "sidewalks": (150, 160, 175),
    "crossings": (225, 225, 225),
    "lane_markings": (255, 255, 255),
    "route": (200, 120, 40),
    "stop_signs": (255, 60, 255),
    "vehicles": (230, 170, 60),
    "bicycles": (0, 150, 255),
    "emergency": (255, 0, 160),
    "pedestrians": (60, 230, 60),
    "ego": (40, 40, 240),
}
TL_COLOURS = {80: (60, 200, 60), 170: (0, 220, 255), 255: (30, 30, 255)}
BACKGROUND = (30, 28, 26)
_TRANSLUCENT = {"route": 0.45}
_TL_SINGLE = {"tl_red": 255, "tl_yellow": 170, "tl_green": 80}  # one-state channels -> their tl_stop_lines value


def colourise(raster: np.ndarray, config: BevConfig, scale: int = 3) -> np.ndarray:
    """(C, H, W) uint8 -> (H*scale, W*scale + legend, 3) BGR picture. History channels are
    drawn fainter the older they are, so motion shows as a trail."""
    h, w = config.size_px
    image = np.empty((h, w, 3), np.float32)
    image[:] = BACKGROUND
    order = {k: i for i, k in enumerate([*KIND_COLOURS, "tl_stop_lines", "tl_green", "tl_yellow", "tl_red"])}
    channels = sorted(enumerate(config.channels), key=lambda ic: (order.get(ic[1].kind, 99), ic[1].time_s))
    oldest = min(config.history_s, default=0.0)
    for ci, channel in channels:
        plane = raster[ci]
        mask = plane > 0
        if not mask.any():
            continue
        age = 0.0 if oldest == 0 else channel.time_s / oldest  # 0 now .. 1 oldest
        strength = 1.0 - 0.65 * age
        if channel.kind in _TL_SINGLE:
            layers = [(mask, TL_COLOURS[_TL_SINGLE[channel.kind]])]
        elif channel.kind == "tl_stop_lines":
            layers = [(plane == value, colour) for value, colour in TL_COLOURS.items()]
        else:
            layers = []
        for sel, colour in layers:
            image[sel] = np.array(colour) * strength + image[sel] * (1 - strength)
        if layers or channel.kind == "tl_stop_lines":
            continue
        colour = np.array(KIND_COLOURS[channel.kind], np.float32)
        if channel.kind == "lane_markings":
            colour = np.where(plane[mask, None] == BROKEN_MARKING, colour * 0.6, colour)
            image[mask] = colour
            continue
        alpha = _TRANSLUCENT.get(channel.kind, 1.0) * strength
        image[mask] = colour * alpha + image[mask] * (1 - alpha)
    picture = cv2.resize(image.astype(np.uint8), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    return np.hstack([picture, _legend(config, h * scale)])


def _legend(config: BevConfig, height: int) -> np.ndarray:
    panel = np.full((height, 190, 3), (20, 20, 20), np.uint8)
    kinds = list(dict.fromkeys(c.kind for c in config.channels))
    entries = [(k, KIND_COLOURS[k]) for k in KIND_COLOURS if k in kinds]
    if any(k.startswith("tl_") for k in kinds):
        entries += [("light green", TL_COLOURS[80]), ("light yellow", TL_COLOURS[170]), ("light red", TL_COLOURS[255])]
    cv2.putText(panel, f"preset {config.name}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    for i, (label, colour) in enumerate(entries):
        y = 44 + 20 * i
        cv2.rectangle(panel, (8, y - 11), (22, y + 1), colour, -1)
        cv2.putText(panel, label, (30, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1, cv2.LINE_AA)
    if config.history_s and min(config.history_s) < 0:
        y = 44 + 20 * len(entries) + 10
        cv2.putText(panel, "fainter = older", (8, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (200, 200, 200), 1, cv2.LINE_AA)
    return panel
