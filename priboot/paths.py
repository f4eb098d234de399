"""Where priboot keeps what it builds (towns, static map caches)."""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "PRIBOOT_CACHE_DIR"


def cache_dir() -> Path:
    """$PRIBOOT_CACHE_DIR, else $XDG_CACHE_HOME/priboot, else ~/.cache/priboot."""
    override = os.environ.get(CACHE_ENV)
    if override:
        return Path(override).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "priboot"
