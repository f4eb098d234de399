"""Pictures of a town: the map with junction control and signals marked (and routes on top)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from priboot.bev.polygon_fill import fill_polygons
from priboot.map.town import Town, lane_polygon

# BGR colours
JUNCTION_COLOURS = {
    "traffic_light": (60, 60, 220),
    "allway_stop": (0, 140, 255),
    "priority_stop": (0, 215, 255),
    "priority": (80, 170, 80),
    "right_before_left": (200, 120, 200),
}
OTHER_JUNCTION = (120, 120, 120)
BACKGROUND = (40, 36, 32)
ROAD = (95, 95, 95)
SIDEWALK = (150, 160, 170)
CROSSING = (235, 235, 235)
SIGNAL_LINE = (40, 40, 255)
STOP_LINE = (255, 60, 255)


@dataclass(frozen=True)
class MapCanvas:
    """Raster geometry of a map picture: world metres -> pixels, north up."""

    origin_m: np.ndarray  # world point at pixel (0, height)
    pixels_per_m: float
    size_px: tuple[int, int]  # width, height

    @classmethod
    def fit(
        cls, bounds_m: tuple[float, float, float, float], max_side_px: int = 1400, margin_m: float = 10.0
    ) -> MapCanvas:
        xmin, ymin, xmax, ymax = bounds_m
        span = max(xmax - xmin, ymax - ymin) + 2 * margin_m
        ppm = max_side_px / span
        width = int(np.ceil((xmax - xmin + 2 * margin_m) * ppm))
        height = int(np.ceil((ymax - ymin + 2 * margin_m) * ppm))
        return cls(np.array([xmin - margin_m, ymin - margin_m]), ppm, (width, height))

    def pixel_from_world(self, points_m: np.ndarray) -> np.ndarray:
        p = (np.asarray(points_m, float) - self.origin_m) * self.pixels_per_m
        return np.stack([p[..., 0], self.size_px[1] - p[..., 1]], axis=-1)

    def int_px(self, points_m: np.ndarray) -> np.ndarray:
        return np.round(self.pixel_from_world(points_m) * 16).astype(np.int32)  # 4-bit subpixel


def draw_town(town: Town, canvas: MapCanvas | None = None) -> tuple[np.ndarray, MapCanvas]:
    canvas = canvas or MapCanvas.fit(town.road_bounds_m)  # framed on the roads, not on stray paths or rails
    width, height = canvas.size_px
    image = np.full((height, width, 3), BACKGROUND, np.uint8)

    def fill(polys: Sequence[np.ndarray], colour: tuple[int, int, int]) -> None:
        if polys:
            fill_polygons(image, [canvas.int_px(p) for p in polys], colour, 4, cv2.LINE_AA)

    lanes = list(town.lanes.values())
    fill([ln.shape_m for ln in lanes if ln.function == "walkingarea" and len(ln.shape_m) >= 3], SIDEWALK)
    fill([lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_sidewalk], SIDEWALK)
    for junction in town.junctions.values():
        if len(junction.polygon_m) >= 3:
            fill([junction.polygon_m], ROAD)
    fill([lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_vehicle_lane], ROAD)
    fill([lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.function == "crossing"], CROSSING)

    for lines, colour in ((town.signal_stop_lines, SIGNAL_LINE), (town.stop_sign_lines, STOP_LINE)):
        for seg in lines.segment_m:
            cv2.polylines(
                image, [canvas.int_px(seg)], False, colour, max(1, int(canvas.pixels_per_m * 0.5)), cv2.LINE_AA, 4
            )

    radius = max(4, int(canvas.pixels_per_m * 3))
    legs: dict[str, set[str]] = {}
    for edge_id, (a, b) in town.edge_nodes.items():
        if town.edge_function[edge_id] == "normal":
            legs.setdefault(a, set()).add(b)
            legs.setdefault(b, set()).add(a)
    for junction in town.junctions.values():
        if len(legs.get(junction.id, ())) < 3 or len(junction.polygon_m) < 3:
            continue  # ends of streets and internal nodes are not junctions a driver meets
        centre = tuple(int(v) for v in canvas.pixel_from_world(junction.centre_m))
        colour = JUNCTION_COLOURS.get(junction.type, OTHER_JUNCTION)
        cv2.circle(image, centre, radius, colour, -1, cv2.LINE_AA)
        cv2.circle(image, centre, radius, (20, 20, 20), 1, cv2.LINE_AA)
    return image, canvas


def draw_legend(
    image: np.ndarray,
    title: str,
    entries: Sequence[tuple[str, tuple[int, int, int]]],
    origin_px: tuple[int, int] = (8, 8),
) -> tuple[int, int]:
    """A boxed legend with its top-left corner at origin_px; returns the box's bottom-right corner."""
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.5
    x0, y0 = origin_px
    box_w, box_h = _legend_size(title, entries)
    cv2.rectangle(image, (x0, y0), (x0 + box_w, y0 + box_h), (25, 25, 25), -1)
    cv2.putText(image, title, (x0 + 8, y0 + 18), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
    for i, (label, colour) in enumerate(entries):
        y = y0 + 38 + 20 * i
        cv2.rectangle(image, (x0 + 8, y - 10), (x0 + 22, y + 2), colour, -1)
        cv2.putText(image, label, (x0 + 30, y), font, scale, (230, 230, 230), 1, cv2.LINE_AA)
    return x0 + box_w, y0 + box_h


Legend = tuple[str, Sequence[tuple[str, tuple[int, int, int]]]]


def _legend_size(title: str, entries: Sequence[tuple[str, tuple[int, int, int]]]) -> tuple[int, int]:
    longest = max([len(title)] + [len(label) + 4 for label, _ in entries])
    return max(220, 12 + 9 * longest), 24 + 20 * len(entries)


def with_legend_panel(image: np.ndarray, legends: Sequence[Legend]) -> np.ndarray:
    """The picture with a panel on its right holding the legends, so that none covers the map."""
    sizes = [_legend_size(title, entries) for title, entries in legends]
    width = max(w for w, _ in sizes) + 16
    height = max(image.shape[0], sum(h + 8 for _, h in sizes) + 8)
    out = np.full((height, image.shape[1] + width, 3), BACKGROUND, np.uint8)
    out[: image.shape[0], : image.shape[1]] = image
    y = 8
    for title, entries in legends:
        _, bottom = draw_legend(out, title, entries, origin_px=(image.shape[1] + 8, y))
        y = bottom + 8
    return out


def town_picture(town: Town) -> np.ndarray:
    image, _ = draw_town(town)
    counts: dict[str, int] = {}
    for j in town.junctions.values():
        counts[j.type] = counts.get(j.type, 0) + 1
    entries = [
        (f"{kind} ({counts.get(kind, 0)})", colour) for kind, colour in JUNCTION_COLOURS.items() if counts.get(kind)
    ]
    entries += [
        ("signal stop line", SIGNAL_LINE),
        ("stop-sign line", STOP_LINE),
        ("sidewalk", SIDEWALK),
        ("crossing", CROSSING),
    ]
    return with_legend_panel(image, [(f"{town.name}: {town.total_road_length_m / 1000:.1f} km of road", entries)])
