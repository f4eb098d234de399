"""Actors from SUMO's view of them (front-bumper positions, navigation angles): one conversion,
shared by the live world and the FCD import."""

from __future__ import annotations

import numpy as np

from logs.frame import Actors


def actors_from_sumo(
    ids: list[str],
    front_m: np.ndarray,
    nav_deg: np.ndarray,
    speed_mps: np.ndarray,
    extent_m: np.ndarray,
    actor_class: np.ndarray,
    blue_light: np.ndarray,
) -> Actors:
    """front_m: (N, 2) front-bumper centres; nav_deg: (N,) 0 = north, clockwise; speed_mps: (N,);
    extent_m: (N, 2) length, width. Returns centre poses with yaw counter-clockwise from +x."""
    if not ids:
        return Actors.empty()
    yaw = np.radians(90.0 - np.asarray(nav_deg, float))
    yaw = np.pi - np.mod(np.pi - yaw, 2 * np.pi)  # wrap to (-pi, pi]
    cos, sin = np.cos(yaw), np.sin(yaw)
    half = 0.5 * extent_m[:, 0]
    return Actors(
        ids=np.array(ids, dtype=str),
        actor_class=np.asarray(actor_class, np.uint8),
        pose=np.stack([front_m[:, 0] - half * cos, front_m[:, 1] - half * sin, yaw], axis=1),
        velocity_mps=np.stack([speed_mps * cos, speed_mps * sin], axis=1),
        extent_m=np.ascontiguousarray(extent_m, float),
        blue_light=np.asarray(blue_light, bool),
    )
