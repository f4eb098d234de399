"""Pictures written as PNG files, whole or not at all."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from logs.atomic import write_atomically
from logs.errors import PribootError


def write_png(path: Path, image: np.ndarray) -> None:
    """Encode a BGR (or grey) image and write it atomically."""
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise PribootError(f"could not encode {path} as PNG")
    write_atomically(Path(path), encoded.tobytes())
