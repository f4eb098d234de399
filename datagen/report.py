"""What a dataset holds, as a table per town and density, and its score distribution as a picture."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from datagen.records import Manifest, RouteRecord, RouteScore, RouteStatus
from priboot.expert.curves import SERIES_COLOURS
from priboot.report.table import format_table

HEADERS = ["town", "density", "routes", "kept", "filtered", "failed", "pending", "frames", "km", "DS", "IRS"]


def _row(name: tuple[str, str], routes: Sequence[RouteRecord]) -> list[object]:
    scores = [r.score for r in routes if r.score is not None]  # completed and filtered routes
    frames = sum(r.frames for r in routes if r.status == RouteStatus.COMPLETED)

    def mean(value: Callable[[RouteScore], float]) -> object:
        return sum(value(s) for s in scores) / len(scores) if scores else "-"

    statuses = [sum(r.status == s for r in routes) for s in RouteStatus]
    km = sum(s.km for s in scores)
    return [*name, len(routes), *statuses, frames, f"{km:.2f}", mean(lambda s: s.ds), mean(lambda s: s.irs)]


def dataset_rows(manifest: Manifest) -> list[list[object]]:
    """Per town and density (then all, if several): routes by status, stored frames, km driven
    and mean DS / IRS of the scored routes; the columns are HEADERS."""
    groups: dict[tuple[str, str], list[RouteRecord]] = defaultdict(list)
    for r in manifest.routes:
        groups[(r.town or r.route.town, r.density)].append(r)
    rows = [_row(key, routes) for key, routes in groups.items()]
    if len(rows) > 1:
        rows.append(_row(("all", ""), manifest.routes))
    return rows


def dataset_table(manifest: Manifest) -> str:
    return format_table(HEADERS, dataset_rows(manifest))


def score_distribution_picture(manifest: Manifest, size: tuple[int, int] = (900, 420)) -> np.ndarray:
    """Histograms of the routes' DS and IRS (10-point bins), side by side."""
    width, height = size
    image = np.full((height, width, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    scores = [r.score for r in manifest.routes if r.score is not None]
    panel_w = (width - 100) // 2
    for k, (key, label) in enumerate((("ds", "Driving Score"), ("irs", "Infraction Rate Score"))):
        values = np.array([getattr(s, key) for s in scores], float)
        counts = np.histogram(values, bins=10, range=(0.0, 100.0))[0] if len(values) else np.zeros(10, int)
        x0, y0, w, h = 40 + k * (panel_w + 20), 50, panel_w, height - 100
        mean = f"mean {values.mean():.1f}" if len(values) else "no scored route"
        cv2.putText(image, f"{label} ({len(values)} routes, {mean})", (x0, 30), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.rectangle(image, (x0, y0), (x0 + w, y0 + h), (0, 0, 0), 1)
        top = max(1, int(counts.max()))
        for b, c in enumerate(counts):
            bx = x0 + b * w // 10
            by = y0 + h - int(round(h * c / top))
            cv2.rectangle(image, (bx + 2, by), (bx + w // 10 - 2, y0 + h), SERIES_COLOURS[k], -1)
            if c:
                cv2.putText(image, str(c), (bx + 4, by - 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(image, str(b * 10), (bx - 6, y0 + h + 16), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(image, "100", (x0 + w - 12, y0 + h + 16), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return image
