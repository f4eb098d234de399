"""Real-world networks that ship inside the eclipse-sumo package, by name: `sumo:<name>` works
wherever a town name does. Most are OpenStreetMap imports of real cities, with what such
networks have (irregular and acute junctions, one-way streets, short internal lanes, missing
sidewalks); `berlin-southeast` and `braunschweig` are kept out of the expert's training data."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from logs.errors import PribootError

PREFIX = "sumo:"


@dataclass(frozen=True)
class SumoNetwork:
    name: str
    relative_path: str  # under SUMO_HOME/tools
    what: str

    @property
    def path(self) -> Path:
        import sumo

        return Path(sumo.SUMO_HOME) / "tools" / self.relative_path


NETWORKS = {
    n.name: n
    for n in (
        SumoNetwork("berlin-southeast", "game/DRT/osm.net.xml",
                    "OpenStreetMap import, Berlin Adlershof and Johannisthal: 2.6 x 3.3 km, 38 km of road"),
        SumoNetwork("koenigs-wusterhausen", "game/A10KW/osm.net.xml",
                    "OpenStreetMap import, Koenigs Wusterhausen and the A10 motorway junction: 2.5 x 3.2 km"),
        SumoNetwork("braunschweig", "game/bs3d/bs.net.xml", "Braunschweig city centre, from city data: 1.6 x 2.1 km"),
        SumoNetwork("ingolstadt", "game/fkk_in/ingolstadt.net.xml.gz", "Ingolstadt, a signalised corridor: 0.4 km"),
        SumoNetwork("braunschweig-junction", "game/fokr_bs_demo/fokr_bs.net.xml.gz",
                    "Braunschweig, the research junction and its streets: 0.45 x 0.4 km"),
    )
}  # fmt: skip
HELD_OUT = ("berlin-southeast", "braunschweig")


def is_sumo_network(town: str) -> bool:
    return town.startswith(PREFIX)


def sumo_network(town: str) -> SumoNetwork:
    """The network a `sumo:<name>` town names, or a one-line error listing the names."""
    name = town.removeprefix(PREFIX)
    if name not in NETWORKS:
        raise PribootError(f"unknown SUMO network {town!r}; known: {', '.join(PREFIX + n for n in NETWORKS)}")
    network = NETWORKS[name]
    if not network.path.is_file():
        raise PribootError(f"{town}: {network.path} is missing from this eclipse-sumo installation")
    return network
