"""Privileged bird's-eye-view rasters of Frames."""

from priboot.bev.config import PRESETS, BevConfig, Channel, preset
from priboot.bev.render import BevRenderer, FrameHistory, check_raster

__all__ = ["PRESETS", "BevConfig", "BevRenderer", "Channel", "FrameHistory", "check_raster", "preset"]
