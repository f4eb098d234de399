"""The camera's and the range scan's settings, validated, and the semantic classes they report."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum

import numpy as np

from logs.errors import PribootError
from logs.frame import ActorClass
from priboot.cli_options import option


class Semantic(IntEnum):
    """A pixel's class (uint8 in the label image). Actor classes follow ActorClass's order."""

    SKY = 0
    TERRAIN = 1  # ground that is neither road nor sidewalk
    ROAD = 2
    LANE_MARKING = 3
    SIDEWALK = 4
    CROSSING = 5
    STOP_LINE = 6
    CAR = 7
    TRUCK = 8
    BUS = 9
    BICYCLE = 10
    MOTORCYCLE = 11
    EMERGENCY = 12
    PEDESTRIAN = 13
    STATIC = 14  # a scenario's cone
    LIGHT_RED = 15
    LIGHT_YELLOW = 16
    LIGHT_GREEN = 17
    LIGHT_OFF = 18
    STOP_SIGN = 19  # the sign of a stop-controlled approach (two-way or all-way)


ACTOR_SEMANTIC = np.array([Semantic.CAR + int(c) for c in ActorClass], np.uint8)  # ActorClass -> Semantic
# Cityscapes-like colours (RGB) for pictures
PALETTE = np.array(
    [
        (70, 130, 180), (81, 0, 81), (128, 64, 128), (255, 255, 255), (244, 35, 232), (200, 200, 200),
        (250, 250, 250), (0, 0, 142), (0, 0, 70), (0, 60, 100), (119, 11, 32), (0, 0, 230), (180, 0, 200),
        (220, 20, 60), (255, 128, 0), (255, 0, 0), (255, 200, 0), (0, 220, 0), (90, 90, 90), (220, 220, 0),
    ],
    np.uint8,
)  # fmt: skip


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera on the ego's roof, looking ahead, and the range scan's beams."""

    width_px: int = option(256, "camera image width (px)")
    height_px: int = option(128, "camera image height (px)")
    fov_deg: float = option(100.0, "horizontal field of view (degrees)")
    forward_m: float = option(0.8, "the camera this far ahead of the ego's centre (m)")
    height_m: float = option(1.6, "the camera this high above the ground (m)")
    pitch_deg: float = option(5.0, "looking down by this much (degrees)")
    max_range_m: float = option(80.0, "nothing farther is drawn; the depth of the sky and of what lies beyond (m)")
    near_m: float = 0.3
    lidar_beams: int = option(360, "range-scan beams over the full circle, the first straight ahead")
    lidar_range_m: float = option(50.0, "range-scan reach (m)")
    lidar_step_m: float = 0.25  # how finely a beam looks for the kerb

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise PribootError(f"camera {f.name} must be a finite number, got {value!r}")
        for name in ("width_px", "height_px", "lidar_beams"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise PribootError(f"camera {name} must be a positive integer, got {getattr(self, name)!r}")
        if not 1.0 <= self.fov_deg <= 170.0:
            raise PribootError(f"camera fov_deg must be within 1-170, got {self.fov_deg}")
        if not -80.0 <= self.pitch_deg <= 80.0:
            raise PribootError(f"camera pitch_deg must be within -80-80, got {self.pitch_deg}")
        for name in ("height_m", "max_range_m", "near_m", "lidar_range_m", "lidar_step_m"):
            if getattr(self, name) <= 0:
                raise PribootError(f"camera {name} must be positive, got {getattr(self, name)}")
        if self.near_m >= self.max_range_m:
            raise PribootError(f"camera near_m ({self.near_m}) must be below max_range_m ({self.max_range_m})")

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / math.tan(math.radians(0.5 * self.fov_deg))
