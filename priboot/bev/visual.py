"""Colour pictures of BEV rasters, with a legend: what people watch to see what the expert sees."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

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
    "stop_signs_pending": (255, 60, 255),
    "vehicles": (230, 170, 60),
    "bicycles": (0, 150, 255),
    "emergency": (255, 0, 160),
    "static_obstacles": (0, 90, 255),
    "pedestrians": (60, 230, 60),
    "ego": (40, 40, 240),
}
TL_COLOURS = {80: (60, 200, 60), 170: (0, 220, 255), 255: (30, 30, 255)}
BACKGROUND = (30, 28, 26)
_TRANSLUCENT = {"route": 0.45}
_TL_SINGLE = {"tl_red": 255, "tl_yellow": 170, "tl_green": 80}  # one-state channels -> their tl_stop_lines value


def colourise(raster: np.ndarray, config: BevConfig, scale: int = 3) -> np.ndarray:
    """(C, H, W) uint8 -> (H*scale, W*scale + legend, 3) BGR picture."""
    h, w = config.size_px
    picture = cv2.resize(composite(raster, config), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    return np.hstack([picture, _legend(config, h * scale)])


@dataclass(frozen=True)
class _Paint:
    """One coat of the composite: where `channel` has `value` (None: any non-zero value), paint
    `colour` with opacity `alpha`."""

    channel: int
    value: int | None
    colour: tuple[int, int, int]
    alpha: float


@lru_cache(maxsize=16)
def _paint_plan(config: BevConfig) -> tuple[_Paint, ...]:
    """The coats, bottom first: kinds in KIND_COLOURS order, then traffic lights; older history
    frames first and fainter (opacity 1 now, 0.35 at the oldest)."""
    order = {k: i for i, k in enumerate([*KIND_COLOURS, "tl_stop_lines", "tl_green", "tl_yellow", "tl_red"])}
    channels = sorted(enumerate(config.channels), key=lambda ic: (order.get(ic[1].kind, 99), ic[1].time_s))
    oldest = min(config.history_s, default=0.0)
    plan = []
    for ci, channel in channels:
        age = 0.0 if oldest == 0 else channel.time_s / oldest  # 0 now .. 1 oldest
        strength = 1.0 - 0.65 * age
        if channel.kind in _TL_SINGLE:
            plan.append(_Paint(ci, None, TL_COLOURS[_TL_SINGLE[channel.kind]], strength))
        elif channel.kind == "tl_stop_lines":
            plan += [_Paint(ci, value, colour, strength) for value, colour in TL_COLOURS.items()]
        elif channel.kind == "lane_markings":
            white = KIND_COLOURS["lane_markings"]
            plan.append(_Paint(ci, None, white, 1.0))
            plan.append(_Paint(ci, BROKEN_MARKING, tuple(int(0.6 * c) for c in white), 1.0))  # type: ignore[arg-type]
        else:
            plan.append(_Paint(ci, None, KIND_COLOURS[channel.kind], _TRANSLUCENT.get(channel.kind, 1.0) * strength))
    return tuple(plan)


@lru_cache(maxsize=16)
def _paint_images(config: BevConfig) -> tuple[np.ndarray, ...]:
    """A solid image of each coat's colour (filling one per frame would cost more than painting)."""
    h, w = config.size_px
    images = []
    for paint in _paint_plan(config):
        solid = np.empty((h, w, 3), np.uint8)
        solid[:] = paint.colour
        solid.flags.writeable = False
        images.append(solid)
    return tuple(images)


def composite(raster: np.ndarray, config: BevConfig) -> np.ndarray:
    """(C, H, W) uint8 -> (H, W, 3) BGR: every channel painted in its colour with OpenCV's
    masked copies. History channels are drawn fainter the older they are, so motion shows as a
    trail."""
    h, w = config.size_px
    image = np.empty((h, w, 3), np.uint8)
    image[:] = BACKGROUND
    blend = np.empty_like(image)
    for paint, solid in zip(_paint_plan(config), _paint_images(config), strict=True):
        plane = raster[paint.channel]
        mask = plane if paint.value is None else cv2.compare(plane, paint.value, cv2.CMP_EQ)
        if not cv2.countNonZero(mask):
            continue
        if paint.alpha < 1.0:
            cv2.addWeighted(solid, paint.alpha, image, 1.0 - paint.alpha, 0.0, dst=blend)
            cv2.copyTo(blend, mask, image)
        else:
            cv2.copyTo(solid, mask, image)
    return image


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
