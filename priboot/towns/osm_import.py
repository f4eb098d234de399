"""`priboot towns import-osm`: an OpenStreetMap extract as a SUMO network a driving user wants.

netconvert with: sidewalks and crossings guessed where OSM lacks them (and walking areas, so
pedestrians cross junctions on them), traffic signals guessed and the ones of one junction
joined, clusters of small junctions joined into one, roundabouts and ramps guessed, only
edges that road users may use (no railways, no waterways), isolated pieces dropped, no
polygons (buildings, land use) written; and the built-in towns' junction corner rules (8 m
corner radius, so turning cars keep off the sidewalk corners; no U-turns except at dead ends).
SUMO's header comment (a timestamp, the input path) is stripped and a .gz output carries no
time, so one extract always gives the same bytes.
"""

from __future__ import annotations

import gzip
import io
import subprocess
import tempfile
from pathlib import Path

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.outputs import OutputKind, claim_output, head_text
from priboot.map.town import Town
from priboot.towns.build import NETCONVERT_CORNER_RULES, strip_generator_header, sumo_tool

NETWORK = OutputKind("a SUMO network (.net.xml)", lambda p: p.is_file() and "<net " in head_text(p))

ROAD_USERS = "passenger,truck,bus,delivery,emergency,motorcycle,bicycle,pedestrian"
_OSM_OPTIONS = [
    "--geometry.remove", "true",
    "--roundabouts.guess", "true",
    "--ramps.guess", "true",
    "--junctions.join", "true",
    "--tls.guess-signals", "true",
    "--tls.discard-simple", "true",
    "--tls.join", "true",
    "--keep-edges.by-vclass", ROAD_USERS,
    "--remove-edges.isolated", "true",
    "--output.street-names", "true",
    "--sidewalks.guess", "true",
    "--sidewalks.guess.min-speed", "0",
    "--sidewalks.guess.max-speed", "17",  # not beside roads faster than ~60 km/h
    "--crossings.guess", "true",
    "--walkingareas", "true",
    "--tls.default-type", "static",
]  # fmt: skip


def _netconvert_errors(stderr: str) -> str:
    """netconvert's own reasons ("Error: ..." lines), without its closing "Quitting (on error)"."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    errors = [line.removeprefix("Error: ") for line in lines if line.startswith("Error:")]
    return "; ".join(errors) or (lines[-1] if lines else "no output")


def import_osm(osm: Path, out: Path, seed: int = 0, overwrite: bool = False) -> tuple[Path, Town]:
    """Convert `osm` (.osm / .osm.xml / .osm.gz) into the SUMO network `out` (.net.xml or
    .net.xml.gz); returns it and its Town. Nothing is written unless the network holds a road a
    car may use; an existing `out` is replaced only with `overwrite`, and only if it is a SUMO
    network other than the input (`logs.outputs`)."""
    osm, out = Path(osm), Path(out)
    if not osm.is_file():
        raise PribootError(f"OpenStreetMap file {osm} does not exist")
    if not out.name.endswith((".net.xml", ".net.xml.gz")):
        raise PribootError(f"--out {out} must end in .net.xml or .net.xml.gz")
    claim_output(out, NETWORK, overwrite, inputs=[osm])
    with tempfile.TemporaryDirectory(prefix="priboot-osm-") as tmp:
        net = Path(tmp) / "osm.net.xml"
        command = [sumo_tool("netconvert"), "--osm-files", str(osm.resolve()), *_OSM_OPTIONS,
                   *NETCONVERT_CORNER_RULES, "--seed", str(seed), "--no-warnings", "true",
                   "--output-file", str(net)]  # fmt: skip
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0 or not net.is_file():
            raise PribootError(f"netconvert could not import {osm}: {_netconvert_errors(done.stderr)}")
        text = strip_generator_header(net.read_text())
        if 'allow="' not in text and "<edge " not in text:
            raise PribootError(f"{osm} holds no roads that netconvert could import; nothing written")
        net.write_text(text)
        town = Town.load(str(net))
        if not town.vehicle_edges():
            raise PribootError(f"{osm} has no road a passenger car may use; nothing written")
    data = text.encode()
    if out.name.endswith(".gz"):
        buffer = io.BytesIO()
        with gzip.GzipFile(fileobj=buffer, mode="wb", mtime=0, filename="") as f:  # no time or name in the header
            f.write(data)
        data = buffer.getvalue()
    write_atomically(out, data)
    return out, town
