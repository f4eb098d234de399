"""Read SUMO floating-car-data (FCD) output: `sumo --fcd-output FILE`, streamed timestep by timestep."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from logs.errors import PribootError


@dataclass(frozen=True)
class FcdObject:
    """One vehicle or person at one timestep, in SUMO's conventions (front bumper, nav degrees)."""

    id: str
    x_m: float
    y_m: float
    angle_deg: float
    speed_mps: float
    type_id: str
    lane_id: str  # "" for persons
    pos_m: float  # position along the lane (vehicles), or 0
    is_person: bool


@dataclass(frozen=True)
class FcdStep:
    time_s: float
    objects: tuple[FcdObject, ...]


def read_fcd(path: Path | str) -> Iterator[FcdStep]:
    path = Path(path)
    if not path.is_file():
        raise PribootError(f"FCD file {path} does not exist")
    try:
        seen_root = False
        for event, elem in ET.iterparse(path, events=("start", "end")):
            if event == "start":
                if not seen_root:
                    if elem.tag != "fcd-export":
                        raise PribootError(f"{path} is not SUMO FCD output (root element <{elem.tag}>)")
                    seen_root = True
                continue
            if elem.tag != "timestep":
                continue
            objects = []
            for child in elem:
                if child.tag not in ("vehicle", "person"):
                    continue
                a = child.attrib
                objects.append(
                    FcdObject(
                        id=a["id"],
                        x_m=float(a["x"]),
                        y_m=float(a["y"]),
                        angle_deg=float(a.get("angle", 0.0)),
                        speed_mps=float(a.get("speed", 0.0)),
                        type_id=a.get("type", ""),
                        lane_id=a.get("lane", ""),
                        pos_m=float(a.get("pos", 0.0)),
                        is_person=child.tag == "person",
                    )
                )
            yield FcdStep(float(elem.attrib["time"]), tuple(objects))
            elem.clear()
    except ET.ParseError as exc:
        raise PribootError(f"FCD file {path} is not well-formed XML: {exc}") from None
    except (KeyError, ValueError) as exc:
        raise PribootError(f"FCD file {path} has a malformed record: {exc}") from None
