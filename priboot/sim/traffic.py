"""Background traffic: vehicle types and the named densities (as in NoCrash).

A density fixes how many vehicles and pedestrians per kilometre of road the world keeps
alive; the world tops the population up once a second from a seeded generator, so the load
stays steady however long a route takes.
"""

from __future__ import annotations

from dataclasses import dataclass

from logs.frame import ActorClass


@dataclass(frozen=True)
class Density:
    name: str
    vehicles_per_km: float
    pedestrians_per_km: float


DENSITIES: dict[str, Density] = {
    "empty": Density("empty", 0.0, 0.0),
    "regular": Density("regular", 5.0, 6.0),
    "dense": Density("dense", 12.0, 15.0),
}


@dataclass(frozen=True)
class VehicleType:
    """A SUMO vType of the background traffic; `share` is its fraction of new vehicles."""

    id: str
    vclass: str
    actor_class: ActorClass
    share: float
    length_m: float
    width_m: float
    max_speed_mps: float
    accel_mps2: float
    decel_mps2: float
    sigma: float = 0.5  # Krauss driver imperfection
    bluelight: bool = False


VEHICLE_TYPES: tuple[VehicleType, ...] = (
    VehicleType("car", "passenger", ActorClass.CAR, 0.76, 4.5, 1.8, 50.0, 2.6, 4.5),
    VehicleType("van", "delivery", ActorClass.CAR, 0.05, 5.4, 2.0, 40.0, 2.2, 4.5),
    VehicleType("truck", "truck", ActorClass.TRUCK, 0.04, 8.5, 2.5, 25.0, 1.3, 4.0),
    VehicleType("bus", "bus", ActorClass.BUS, 0.03, 12.0, 2.5, 20.0, 1.2, 4.0),
    VehicleType("motorcycle", "motorcycle", ActorClass.MOTORCYCLE, 0.04, 2.2, 0.9, 45.0, 4.0, 7.0),
    VehicleType("bicycle", "bicycle", ActorClass.BICYCLE, 0.06, 1.7, 0.65, 6.0, 1.2, 3.0),
    VehicleType("emergency", "emergency", ActorClass.EMERGENCY, 0.02, 6.5, 2.2, 30.0, 2.6, 5.0, bluelight=True),
)

PEDESTRIAN_TYPE = "pedestrian"
# A traffic cone a scenario stands in the road (ConstructionObstacle): a held SUMO vehicle so that
# SUMO's drivers stop behind it, with the static-obstacle class in the Frames
CONE_TYPE = "cone"
CONE_SIZE_M = 0.6

EGO_TYPE = "ego"

ACTOR_CLASS_BY_VCLASS: dict[str, ActorClass] = {
    "passenger": ActorClass.CAR,
    "private": ActorClass.CAR,
    "taxi": ActorClass.CAR,
    "delivery": ActorClass.CAR,
    "evehicle": ActorClass.CAR,
    "hov": ActorClass.CAR,
    "truck": ActorClass.TRUCK,
    "trailer": ActorClass.TRUCK,
    "bus": ActorClass.BUS,
    "coach": ActorClass.BUS,
    "bicycle": ActorClass.BICYCLE,
    "scooter": ActorClass.BICYCLE,
    "motorcycle": ActorClass.MOTORCYCLE,
    "moped": ActorClass.MOTORCYCLE,
    "emergency": ActorClass.EMERGENCY,
    "pedestrian": ActorClass.PEDESTRIAN,
}


def vtypes_xml(ego_length_m: float, ego_width_m: float) -> str:
    """An additional file defining every vType the world uses, the ego's included."""
    lines = ["<additional>"]
    for t in VEHICLE_TYPES:
        shape = ' guiShape="emergency"' if t.bluelight else ""
        lines.append(
            f'  <vType id="{t.id}" vClass="{t.vclass}" length="{t.length_m}" width="{t.width_m}" '
            f'maxSpeed="{t.max_speed_mps}" accel="{t.accel_mps2}" decel="{t.decel_mps2}" '
            f'sigma="{t.sigma}" speedDev="0.1"{shape}>'
        )
        if t.bluelight:
            lines.append('    <param key="has.bluelight.device" value="true"/>')
        lines.append("  </vType>")
    lines.append(f'  <vType id="{PEDESTRIAN_TYPE}" vClass="pedestrian" length="0.3" width="0.5" speedDev="0.15"/>')
    lines.append(
        f'  <vType id="{CONE_TYPE}" vClass="passenger" length="{CONE_SIZE_M}" width="{CONE_SIZE_M}" '
        'minGap="0.2" maxSpeed="1" sigma="0"/>'
    )
    lines.append(
        f'  <vType id="{EGO_TYPE}" vClass="passenger" length="{ego_length_m}" width="{ego_width_m}" '
        'maxSpeed="25" accel="2.6" decel="4.5" sigma="0.0" speedFactor="1.0" speedDev="0"/>'
    )
    lines.append("</additional>\n")
    return "\n".join(lines)
