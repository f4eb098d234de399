"""Build built-in towns from their recipes, into the cache, deterministically.

Pipeline: netgenerate writes the raw street graph as plain XML; junction control and street
classes are applied to that XML (seeded, in sorted id order); netconvert then builds the final
network with sidewalks, crossings and walking areas, so connections are computed for the final
lane counts. SUMO's header comment (a timestamp and temporary paths) is stripped, so one recipe
always gives the same bytes.
"""

from __future__ import annotations

import hashlib
import os
import random
import re
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import sumo

from logs.atomic import write_atomically
from logs.errors import PribootError
from priboot.paths import cache_dir
from priboot.towns.recipe import CONTROLLED_TYPES, TownRecipe, load_recipe

# Bump when the pipeline below changes what a recipe produces.
PIPELINE_VERSION = "2"  # 2: 8 m junction corner radius (cars no longer sweep sidewalk corners)
REQUIRED_JUNCTION_TYPES = ("traffic_light", "priority", "allway_stop")

# Junction corners every priboot network gets (built-in towns and OSM imports): an 8 m radius, so
# turning cars no longer sweep sidewalk corners, and no U-turns except at dead ends.
NETCONVERT_CORNER_RULES = [
    "--no-turnarounds.except-deadend", "true",
    "--junctions.corner-detail", "5",
    "--default.junctions.radius", "8",
    "--default.sidewalk-width", "2.0",
]  # fmt: skip
_NETCONVERT_OPTIONS = [
    "--sidewalks.guess", "true",
    "--sidewalks.guess.min-speed", "0",
    "--sidewalks.guess.max-speed", "25",
    "--crossings.guess", "true",
    "--walkingareas", "true",
    "--tls.default-type", "static",
    *NETCONVERT_CORNER_RULES,
    "--offset.disable-normalization", "true",
]  # fmt: skip


def sumo_tool(name: str) -> str:
    return str(Path(sumo.SUMO_HOME) / "bin" / name)


def _sumo_env() -> dict[str, str]:
    return {**os.environ, "SUMO_HOME": str(sumo.SUMO_HOME)}


def _sumo_version() -> str:
    out = subprocess.run([sumo_tool("netconvert"), "--version"], capture_output=True, text=True)
    return out.stdout.splitlines()[0] if out.stdout else "unknown"


def recipe_key(recipe: TownRecipe) -> str:
    digest = hashlib.sha256()
    for part in (recipe.source_text, PIPELINE_VERSION, _sumo_version()):
        digest.update(part.encode())
        digest.update(b"\0")
    return digest.hexdigest()[:12]


def town_cache_dir() -> Path:
    return cache_dir() / "towns"


def cached_town_path(name: str) -> Path:
    recipe = load_recipe(name)
    return town_cache_dir() / f"{name}-{recipe_key(recipe)}.net.xml"


def strip_generator_header(xml_text: str) -> str:
    """Drop SUMO's leading '<!-- generated on ... -->' comment (timestamp and options)."""
    return re.sub(r"<!-- generated on .*?-->\s*", "", xml_text, count=1, flags=re.S)


def _run(cmd: list[str], what: str) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True, env=_sumo_env())
    if result.returncode != 0:
        lines = [ln for ln in (result.stderr or result.stdout).splitlines() if ln.strip()]
        detail = lines[-1] if lines else f"exit code {result.returncode}"
        raise PribootError(f"{what} failed: {detail}")


def _netgenerate_args(recipe: TownRecipe) -> list[str]:
    args = [f"--{recipe.generator}"]
    for key, value in recipe.netgenerate.items():
        if isinstance(value, bool):
            args += [f"--{key}", "true" if value else "false"]
        else:
            args += [f"--{key}", str(value)]
    return args


def _node_degrees(edges: ET.Element) -> dict[str, set[str]]:
    neighbours: dict[str, set[str]] = {}
    for edge in edges.iter("edge"):
        a, b = edge.get("from"), edge.get("to")
        if a is None or b is None:
            continue
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    return neighbours


def apply_junction_control(recipe: TownRecipe, nodes: ET.Element, edges: ET.Element) -> None:
    """Set each inner junction's type: rules first, then seeded shares of the rest."""
    neighbours = _node_degrees(edges)
    inner = sorted(n.get("id", "") for n in nodes.iter("node") if len(neighbours.get(n.get("id", ""), ())) >= 3)
    chosen: dict[str, str] = {}
    for rule in recipe.junction_rules:
        pattern = re.compile(rule.match)
        for node_id in inner:
            if node_id not in chosen and pattern.search(node_id):
                chosen[node_id] = rule.type
    free = [n for n in inner if n not in chosen]
    random.Random(recipe.seed).shuffle(free)
    start = 0
    for kind in CONTROLLED_TYPES:
        share = recipe.junction_shares.get(kind, 0.0)
        count = max(1, round(share * len(free))) if share > 0 else 0
        for node_id in free[start : start + count]:
            chosen[node_id] = kind
        start += count
    for node in nodes.iter("node"):
        node_id = node.get("id", "")
        if node_id in inner:
            node.set("type", chosen.get(node_id, "priority"))
            node.attrib.pop("tl", None)


def apply_street_rules(recipe: TownRecipe, edges: ET.Element) -> None:
    rules = [(re.compile(r.match), r) for r in recipe.street_rules]
    for edge in edges.iter("edge"):
        edge_id = edge.get("id", "")
        for pattern, rule in rules:
            if pattern.search(edge_id):
                edge.set("numLanes", str(rule.lanes))
                edge.set("speed", f"{rule.speed_mps:.2f}")
                edge.set("priority", str(rule.priority))
                for lane in list(edge.iter("lane")):  # per-lane overrides would fight numLanes
                    edge.remove(lane)
                break


def check_town_network(name: str, net_xml: str) -> None:
    """A built-in town promises these; a recipe that breaks the promise fails its build."""
    types = set(re.findall(r'<junction id="[^"]*" type="([a-z_]+)"', net_xml))
    missing = [t for t in REQUIRED_JUNCTION_TYPES if t not in types]
    if missing:
        raise PribootError(f"town recipe '{name}' builds a network without {', '.join(missing)} junctions")
    if 'function="crossing"' not in net_xml or 'function="walkingarea"' not in net_xml:
        raise PribootError(f"town recipe '{name}' builds a network without crossings or walking areas")


def build_network_text(recipe: TownRecipe) -> str:
    """Run the whole pipeline in a temporary directory; return the network XML text."""
    with tempfile.TemporaryDirectory(prefix=f"priboot-{recipe.name}-") as tmp:
        work = Path(tmp)
        _run(
            [sumo_tool("netgenerate"), *_netgenerate_args(recipe), "--seed", str(recipe.seed),
             "--default-junction-type", "priority", "--plain-output-prefix", str(work / "plain"),
             "--output-file", str(work / "raw.net.xml")],
            f"netgenerate for town '{recipe.name}'",
        )  # fmt: skip
        nodes_tree = ET.parse(work / "plain.nod.xml")
        edges_tree = ET.parse(work / "plain.edg.xml")
        apply_junction_control(recipe, nodes_tree.getroot(), edges_tree.getroot())
        apply_street_rules(recipe, edges_tree.getroot())
        nodes_tree.write(work / "town.nod.xml")
        edges_tree.write(work / "town.edg.xml")
        _run(
            [sumo_tool("netconvert"), "--node-files", str(work / "town.nod.xml"),
             "--edge-files", str(work / "town.edg.xml"), *_NETCONVERT_OPTIONS,
             "--seed", str(recipe.seed), "--output-file", str(work / "town.net.xml")],
            f"netconvert for town '{recipe.name}'",
        )  # fmt: skip
        text = strip_generator_header((work / "town.net.xml").read_text())
    check_town_network(recipe.name, text)
    return text


def build_town(name: str, force: bool = False) -> Path:
    """Return the cached network of a built-in town, building it if missing or stale."""
    recipe = load_recipe(name)
    path = town_cache_dir() / f"{name}-{recipe_key(recipe)}.net.xml"
    if path.is_file() and not force:
        return path
    write_atomically(path, build_network_text(recipe).encode())
    for stale in path.parent.glob(f"{name}-*.net.xml"):
        if stale != path:
            stale.unlink(missing_ok=True)
    return path
