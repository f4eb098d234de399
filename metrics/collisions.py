"""Collisions: the ego's oriented footprint against actors' footprints and against the map.

A contact is counted once: another event with the same actor (or with the layout) needs the
two to have been apart for CONTACT_SEPARATION_S first, as the leaderboard ignores repeated
collisions with one actor within its 5 s window.

Layout rule: priboot towns have no building polygons, so the layout is everything outside the
drivable area (car lanes and junction interiors; sidewalks, walking areas and verges are not
drivable). The ego collides with the layout when more than LAYOUT_OFF_FRACTION of its footprint
(sampled every 0.25 m over the box) lies off drivable ground: about 0.2 m over the kerb along
the whole car, or a corner cut across a sidewalk.
"""

from __future__ import annotations

import numpy as np

from logs.frame import ACTOR_CLASS_NAMES, ActorClass, Frame
from metrics.context import Detector, RouteContext, ego_extent_m, ego_pose
from metrics.events import Infraction, InfractionKind
from priboot.map.geometry import boxes_penetration_m

CONTACT_SEPARATION_S = 5.0
CONTACT_DEPTH_M = 0.0
LAYOUT_OFF_FRACTION = 0.10
LAYOUT_ID = "layout"


class Contacts:
    """Remembers when the ego last touched each thing; says when a new contact begins."""

    def __init__(self) -> None:
        self._last_touch_s: dict[str, float] = {}

    def touch(self, key: str, time_s: float) -> bool:
        last = self._last_touch_s.get(key)
        self._last_touch_s[key] = time_s
        return last is None or time_s - last > CONTACT_SEPARATION_S


# The leaderboard counts static props (cones) as layout: CollisionTest's "static" collisions
_COLLISION_KIND = {
    ActorClass.PEDESTRIAN: InfractionKind.COLLISION_PEDESTRIAN,
    ActorClass.STATIC: InfractionKind.COLLISION_LAYOUT,
}


class ActorCollisions(Detector):
    """Collisions with vehicles (bicycles included) and pedestrians."""

    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._contacts = Contacts()

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        actors = frame.actors
        if not len(actors):
            return []
        ego = frame.ego
        # broad phase: only actors whose bounding circles reach the ego's
        reach = 0.5 * (np.hypot(ego.length_m, ego.width_m) + np.hypot(actors.extent_m[:, 0], actors.extent_m[:, 1]))
        gap = actors.pose[:, :2] - (ego.x_m, ego.y_m)
        near = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= reach**2)
        if not len(near):
            return []
        depth_m = boxes_penetration_m(ego_pose(ego), ego_extent_m(ego), actors.pose[near], actors.extent_m[near])
        hits = near[depth_m > CONTACT_DEPTH_M]
        events = []
        for i in hits.tolist():
            actor_id = str(actors.ids[i])
            if not self._contacts.touch(actor_id, frame.time_s):
                continue
            actor_class = int(actors.actor_class[i])
            kind = _COLLISION_KIND.get(actor_class, InfractionKind.COLLISION_VEHICLE)
            class_name = ACTOR_CLASS_NAMES[actor_class]
            other_speed = float(np.hypot(*actors.velocity_mps[i]))
            description = f"hit {class_name} {actor_id} at {ego.speed_mps:.1f} m/s (it moved at {other_speed:.1f} m/s)"
            events.append(Infraction.at_ego(frame, kind, description, other_id=actor_id, other_class=class_name))
        return events


class LayoutCollisions(Detector):
    """Collisions with the map: the footprint leaves the drivable area."""

    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._area = context.town.drivable_area
        self._contacts = Contacts()

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        ego = frame.ego
        off = 1.0 - self._area.box_fraction(ego.x_m, ego.y_m, ego.yaw_rad, ego.length_m, ego.width_m)
        if off <= LAYOUT_OFF_FRACTION or not self._contacts.touch(LAYOUT_ID, frame.time_s):
            return []
        description = f"left the road: {100 * off:.0f}% of the footprint off drivable ground at {ego.speed_mps:.1f} m/s"
        return [
            Infraction.at_ego(
                frame, InfractionKind.COLLISION_LAYOUT, description, other_id=LAYOUT_ID, other_class="static"
            )
        ]
