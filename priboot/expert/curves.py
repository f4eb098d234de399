"""A PNG of training curves, drawn with OpenCV (no plotting library needed)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

SERIES_COLOURS = [(200, 120, 30), (30, 140, 240), (60, 180, 60), (180, 60, 180)]  # BGR


def curves_picture(
    series: dict[str, Sequence[float]],
    title: str,
    markers: Sequence[tuple[int, str]] = (),
    size: tuple[int, int] = (900, 520),
    x_label: str = "epoch",
    x_ticks: Sequence[str] | None = None,
) -> np.ndarray:
    """Lines over epochs (x = index) for each named series; markers: (epoch, label) vertical lines;
    `x_ticks`: each index's label (default 1, 2, ...), at most a dozen drawn."""
    width, height = size
    left, right, top, bottom = 70, 20, 40, 50
    image = np.full((height, width, 3), 255, np.uint8)
    values = [v for s in series.values() for v in s if np.isfinite(v)]
    n = max((len(s) for s in series.values()), default=0)
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(image, title, (left, 25), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    if not values or n == 0:
        return image
    lo, hi = min(values), max(values)
    if hi - lo < 1e-9:
        hi = lo + 1.0
    lo, hi = lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo)

    def px(i: float, v: float) -> tuple[int, int]:
        x = left + (width - left - right) * (i / max(1, n - 1))
        y = top + (height - top - bottom) * (1 - (v - lo) / (hi - lo))
        return int(round(x)), int(round(y))

    cv2.rectangle(image, (left, top), (width - right, height - bottom), (0, 0, 0), 1)
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        y = px(0, v)[1]
        cv2.line(image, (left - 4, y), (left, y), (0, 0, 0), 1)
        cv2.putText(image, f"{v:.3g}", (5, y + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    ticks = list(x_ticks) if x_ticks is not None else [str(i + 1) for i in range(n)]
    for i in range(0, n, max(1, -(-n // 12))):
        x = px(i, lo)[0]
        cv2.putText(image, ticks[i], (x - 4, height - bottom + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, x_label, (width // 2 - 20, height - 12), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for epoch, label in markers:
        x = px(epoch, lo)[0]
        cv2.line(image, (x, top), (x, height - bottom), (160, 160, 160), 1)
        cv2.putText(image, label, (x + 3, top + 14), font, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    for k, (name, s) in enumerate(series.items()):
        colour = SERIES_COLOURS[k % len(SERIES_COLOURS)]
        points = np.array([px(i, v) for i, v in enumerate(s) if np.isfinite(v)], np.int32)
        if len(points) > 1:
            cv2.polylines(image, [points], False, colour, 2, cv2.LINE_AA)
        for p in points:
            cv2.circle(image, tuple(int(c) for c in p), 3, colour, -1, cv2.LINE_AA)
        legend_top = top + (38 if markers else 20)  # below the markers' labels
        cv2.putText(image, name, (width - right - 150, legend_top + 18 * k), font, 0.5, colour, 1, cv2.LINE_AA)
    return image
