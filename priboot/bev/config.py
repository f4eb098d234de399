"""BEV raster configuration: geometry, channel list and history, with named presets.

A channel is a kind (what is drawn) at a time offset (seconds, <= 0; 0 = the frame itself).
Static kinds come from the town and do not move: they take no time offset. Channel names are
the kind, plus "@-1.5s" style suffixes for history channels; they are part of the config.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace

from logs.errors import PribootError

STATIC_KINDS = ("drivable", "lane_markings", "sidewalks", "crossings", "stop_signs")
DYNAMIC_KINDS = (
    "route",
    "ego",
    "vehicles",  # every actor but the ego and pedestrians: cars, trucks, buses, motorcycles, bicycles, emergency, cones
    "static_obstacles",  # a scenario's static props (traffic cones), apart from what moves, as PlanT keeps them
    "bicycles",
    "pedestrians",
    "emergency",  # emergency vehicles with the blue light on
    "tl_stop_lines",  # signal stop lines by state: green 80, yellow 170, red 255 (Roach's values)
    "tl_red",
    "tl_yellow",
    "tl_green",
    "stop_signs_pending",  # PRIBOOT's stop mask: stop-sign lines the ego has not yet stopped at
)
# Kinds that hold the drive's memory, not a frame's state: they have no history channels.
NOW_ONLY_KINDS = ("stop_signs_pending",)
KINDS = STATIC_KINDS + DYNAMIC_KINDS
BROKEN_MARKING = 120  # lane markings: solid 255, broken 120 (Roach)


@dataclass(frozen=True)
class Channel:
    kind: str
    time_s: float = 0.0

    @property
    def name(self) -> str:
        return self.kind if self.time_s == 0 else f"{self.kind}@{self.time_s:+.1f}s"


@dataclass(frozen=True)
class BevConfig:
    """size_px: (height, width); ego_px: (row, col) of the ego centre, heading up (towards row 0)."""

    name: str
    size_px: tuple[int, int]
    pixels_per_m: float
    ego_px: tuple[float, float]
    channels: tuple[Channel, ...]
    route_width_m: float = 3.0
    stop_line_width_m: float = 0.6
    # pedestrians drawn at least this long and wide: a person (0.3 x 0.5 m) is a few pixels at 3 px/m
    pedestrian_min_m: float = 0.0

    def __post_init__(self) -> None:
        h, w = self.size_px
        if h < 8 or w < 8:
            raise PribootError(f"BEV config {self.name!r}: size_px must be at least 8 x 8, got {self.size_px}")
        if self.pixels_per_m <= 0:
            raise PribootError(f"BEV config {self.name!r}: pixels_per_m must be positive")
        if not (0 <= self.ego_px[0] < h and 0 <= self.ego_px[1] < w):
            raise PribootError(f"BEV config {self.name!r}: ego_px {self.ego_px} lies outside the raster")
        if not 0.0 <= self.pedestrian_min_m <= 5.0:  # also refuses NaN
            raise PribootError(f"BEV config {self.name!r}: pedestrian_min_m must be 0-5 m, got {self.pedestrian_min_m}")
        if not self.channels:
            raise PribootError(f"BEV config {self.name!r}: no channels")
        for c in self.channels:
            if c.kind not in KINDS:
                raise PribootError(
                    f"BEV config {self.name!r}: unknown channel kind {c.kind!r}; known: {', '.join(KINDS)}"
                )
            if c.time_s > 0 or (c.kind in STATIC_KINDS + NOW_ONLY_KINDS and c.time_s != 0):
                raise PribootError(f"BEV config {self.name!r}: channel {c.name} has an invalid time offset")
        names = self.channel_names
        if len(set(names)) != len(names):
            raise PribootError(f"BEV config {self.name!r}: a channel appears twice")

    @property
    def channel_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)

    @property
    def history_s(self) -> tuple[float, ...]:
        return tuple(sorted({c.time_s for c in self.channels if c.kind not in STATIC_KINDS}))

    @property
    def static_kinds(self) -> tuple[str, ...]:
        return tuple(c.kind for c in self.channels if c.kind in STATIC_KINDS)

    @property
    def view_m(self) -> dict[str, float]:
        """Metres covered ahead, behind, left and right of the ego."""
        h, w = self.size_px
        row, col = self.ego_px
        ppm = self.pixels_per_m
        return {"ahead": row / ppm, "behind": (h - row) / ppm, "left": col / ppm, "right": (w - col) / ppm}

    def static_key(self) -> str:
        """What the static layers depend on: resolution and static kinds (not the view)."""
        data = json.dumps({"ppm": self.pixels_per_m, "kinds": sorted(set(self.static_kinds))})
        return hashlib.sha256(data.encode()).hexdigest()[:12]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> BevConfig:
        try:
            return cls(
                name=str(data["name"]),
                size_px=tuple(data["size_px"]),  # type: ignore[arg-type]
                pixels_per_m=float(data["pixels_per_m"]),
                ego_px=tuple(data["ego_px"]),  # type: ignore[arg-type]
                channels=tuple(Channel(**c) for c in data["channels"]),
                route_width_m=float(data.get("route_width_m", 3.0)),
                stop_line_width_m=float(data.get("stop_line_width_m", 0.6)),
                pedestrian_min_m=float(data.get("pedestrian_min_m", 0.0)),  # configs from before it: 0
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PribootError(f"malformed BEV config: {exc}") from None


def _history(kind: str, times: tuple[float, ...]) -> tuple[Channel, ...]:
    return tuple(Channel(kind, t) for t in times)


ROACH_HISTORY_S = (-1.5, -1.0, -0.5, 0.0)
# The static map with PRIBOOT's stop mask for the stop signs: a network that sees every stop
# line all the time cannot tell whether it has already stopped at the one ahead.
_STOP_MASKED_STATIC = (
    *(Channel(k) for k in STATIC_KINDS if k != "stop_signs"),
    Channel("stop_signs_pending"),
)

PRESETS: dict[str, BevConfig] = {
    # 144 x 144 at 3 px/m: 41.3 m ahead covers stopping from 50 km/h (1 s reaction + 4.5 m/s^2 braking
    # = 35 m) with margin; 6.7 m behind, 24 m each side. Small enough for fast CPU training.
    "default": BevConfig(
        name="default",
        size_px=(144, 144),
        pixels_per_m=3.0,
        ego_px=(124.0, 72.0),
        channels=(
            *_STOP_MASKED_STATIC,
            Channel("route"),
            Channel("ego"),
            *_history("vehicles", (-1.0, -0.5, 0.0)),
            *_history("pedestrians", (-1.0, -0.5, 0.0)),
            Channel("bicycles"),
            Channel("emergency"),
            Channel("tl_stop_lines"),
        ),
    ),
    # Roach (Zhang et al. 2021): 192 x 192 at 5 px/m, ego 40 px above the bottom edge, 15 channels.
    "roach": BevConfig(
        name="roach",
        size_px=(192, 192),
        pixels_per_m=5.0,
        ego_px=(152.0, 96.0),
        channels=(
            Channel("drivable"),
            Channel("route"),
            Channel("lane_markings"),
            *_history("vehicles", ROACH_HISTORY_S),
            *_history("pedestrians", ROACH_HISTORY_S),
            *_history("tl_stop_lines", ROACH_HISTORY_S),
        ),
    ),
    # PRIBOOT: 14 masks over a forward-biased 80 m x 100 m field, 70 m ahead of the ego.
    "priboot": BevConfig(
        name="priboot",
        size_px=(280, 224),
        pixels_per_m=2.8,
        ego_px=(196.0, 112.0),
        channels=(
            *_STOP_MASKED_STATIC,
            *(Channel(k) for k in ("route", "ego", "vehicles", "bicycles", "pedestrians", "emergency")),
            Channel("tl_red"),
            Channel("tl_yellow"),
            Channel("tl_green"),
        ),
    ),
}


# `default` and a channel of the static obstacles alone (the expert issue's lever: in `default` a
# cone is a small square in the vehicles channel, on the route, like a car that will move)
PRESETS["default-obstacles"] = replace(
    PRESETS["default"], name="default-obstacles",
    channels=(*PRESETS["default"].channels, Channel("static_obstacles")),
)  # fmt: skip
# `default` with every pedestrian drawn at least 1 m x 1 m (3 x 3 px), the lever after the
# expert hit people standing on crossings, 5 px each in `default` (BENCHMARKS.md, issue 42)
PRESETS["default-wide-pedestrians"] = replace(PRESETS["default"], name="default-wide-pedestrians", pedestrian_min_m=1.0)


def preset(name: str) -> BevConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise PribootError(f"unknown BEV preset {name!r}; known: {', '.join(PRESETS)}") from None
