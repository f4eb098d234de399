"""Build built-in towns from their recipes, into the cache, deterministically.

Pipeline: netgenerate writes the raw street graph as plain XML; junction control and street
classes are applied to that XML (seeded, in sorted id order); netconvert then builds the final
network with sidewalks, crossings and walking areas, so connections are computed for the final
lane counts. SUMO's header comment (a timestamp and temporary paths) is stripped, so one recipe
always gives the same bytes.
"""

from __future__ import annotations

import random
import re
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from logs.errors import PribootError
from priboot.towns.cache import is_intact, recipe_network_path, sumo_env, sumo_tool, write_built_network
from priboot.towns.generated import StreetGeometry, generated_recipe
from priboot.towns.recipe import CONTROLLED_TYPES, TownRecipe, load_recipe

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


def strip_generator_header(xml_text: str) -> str:
    """Drop SUMO's leading '<!-- generated on ... -->' comment (timestamp and options)."""
    return re.sub(r"<!-- generated on .*?-->\s*", "", xml_text, count=1, flags=re.S)


def _run(cmd: list[str], what: str) -> None:
    result = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env())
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


def _street_graph(edges: ET.Element) -> dict[tuple[str, str], list[ET.Element]]:
    """Streets: the edges between two nodes (one or both directions), by sorted node pair."""
    streets: dict[tuple[str, str], list[ET.Element]] = {}
    for edge in edges.iter("edge"):
        a, b = edge.get("from", ""), edge.get("to", "")
        streets.setdefault((min(a, b), max(a, b)), []).append(edge)
    return dict(sorted(streets.items()))


def _connected(nodes: set[str], arcs: set[tuple[str, str]], directed: bool) -> bool:
    """Every node reaches every other (strongly, when directed)."""
    if not nodes:
        return True

    def reach(forward: bool) -> set[str]:
        nxt: dict[str, set[str]] = {}
        for a, b in arcs:
            nxt.setdefault(a if forward else b, set()).add(b if forward else a)
            if not directed:
                nxt.setdefault(b, set()).add(a)
        start = min(nodes)
        seen, todo = {start}, [start]
        while todo:
            for n in nxt.get(todo.pop(), ()):
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        return seen

    return reach(True) >= nodes and (not directed or reach(False) >= nodes)


def apply_street_geometry(geometry: StreetGeometry, seed: int, nodes: ET.Element, edges: ET.Element) -> None:
    """A generated town's streets (see priboot.towns.generated): seeded, in sorted id order."""
    rng = random.Random(seed)
    by_id = {n.get("id", ""): n for n in nodes.iter("node")}
    streets = _street_graph(edges)
    degree: dict[str, int] = {}
    for a, b in streets:
        degree[a], degree[b] = degree.get(a, 0) + 1, degree.get(b, 0) + 1
    if geometry.jitter_m > 0:
        for node_id in sorted(by_id):
            if degree.get(node_id, 0) >= 2:  # dead ends keep their place: the attach length stays
                node = by_id[node_id]
                for axis in ("x", "y"):
                    node.set(
                        axis, f"{float(node.get(axis, 0)) + rng.uniform(-geometry.jitter_m, geometry.jitter_m):.2f}"
                    )
        for edge in edges.iter("edge"):
            edge.attrib.pop("shape", None)  # straight between the moved nodes
    if geometry.remove_share > 0:
        candidates = [s for s in streets if degree[s[0]] >= 3 and degree[s[1]] >= 3]
        rng.shuffle(candidates)
        wanted = round(geometry.remove_share * len(candidates))
        for street in candidates:
            if wanted == 0:
                break
            a, b = street
            rest = {s for s in streets if s != street}
            if degree[a] >= 3 and degree[b] >= 3 and _connected(set(degree), rest, directed=False):
                for edge in streets.pop(street):
                    edges.remove(edge)
                degree[a], degree[b], wanted = degree[a] - 1, degree[b] - 1, wanted - 1
    if geometry.oneway_share > 0:
        arcs = {(e.get("from", ""), e.get("to", "")) for pair in streets.values() for e in pair}
        candidates = [s for s, pair in streets.items() if len(pair) == 2]
        rng.shuffle(candidates)
        for street in candidates[: round(geometry.oneway_share * len(candidates))]:
            edge = streets[street][rng.randrange(2)]
            arc = (edge.get("from", ""), edge.get("to", ""))
            if _connected(set(degree), arcs - {arc}, directed=True):  # every place stays reachable
                arcs.discard(arc)
                edges.remove(edge)
                streets[street].remove(edge)
    for street, pair in streets.items():
        lanes = rng.randint(1, geometry.max_lanes)
        speed = rng.choice(geometry.speeds_mps)
        if len(pair) == 1:  # a one-way street carries the traffic of two
            lanes = min(4, lanes + 1)
        offset = rng.uniform(-geometry.bow_m, geometry.bow_m) if geometry.bow_m > 0 else 0.0
        for edge in pair:
            edge.set("numLanes", str(lanes))
            edge.set("speed", f"{speed:.2f}")
            edge.set("priority", str(1 + geometry.speeds_mps.index(speed)))
            if offset:
                edge.set("shape", _bowed(by_id[edge.get("from", "")], by_id[edge.get("to", "")], offset, street))
    if geometry.arterials:
        _make_arterials(geometry.arterials, rng, streets)


def _bowed(start: ET.Element, end: ET.Element, offset_m: float, street: tuple[str, str]) -> str:
    """A street's centre line bowed sideways by offset_m at its middle (a quadratic curve); both
    directions of a street bow the same way."""
    a = (float(start.get("x", 0)), float(start.get("y", 0)))
    b = (float(end.get("x", 0)), float(end.get("y", 0)))
    if start.get("id") != street[0]:  # bow relative to the street's own (sorted) direction
        offset_m = -offset_m
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = max(1e-6, (dx * dx + dy * dy) ** 0.5)
    control = (a[0] + dx / 2 - dy / length * 2 * offset_m, a[1] + dy / 2 + dx / length * 2 * offset_m)
    points = []
    for i in range(9):
        t = i / 8
        x = (1 - t) ** 2 * a[0] + 2 * (1 - t) * t * control[0] + t * t * b[0]
        y = (1 - t) ** 2 * a[1] + 2 * (1 - t) * t * control[1] + t * t * b[1]
        points.append(f"{x:.2f},{y:.2f}")
    return " ".join(points)


def _make_arterials(count: int, rng: random.Random, streets: dict[tuple[str, str], list[ET.Element]]) -> None:
    """Grid lines (netgenerate names nodes <column letter><row number>) made 3-4 lane, 60-70 km/h."""
    lines: dict[str, list[tuple[str, str]]] = {}
    for a, b in streets:
        if a[:1] == b[:1] and a[:1].isalpha():
            lines.setdefault(f"col {a[:1]}", []).append((a, b))
        if a[1:] == b[1:] and a[1:].isdigit():
            lines.setdefault(f"row {a[1:]}", []).append((a, b))
    names = sorted(lines)
    rng.shuffle(names)
    for name in names[:count]:
        lanes, speed = rng.randint(3, 4), rng.choice((16.67, 19.44))
        for street in lines[name]:
            for edge in streets[street]:
                edge.set("numLanes", str(lanes if len(streets[street]) == 2 else min(4, lanes + 1)))
                edge.set("speed", f"{speed:.2f}")
                edge.set("priority", "9")


def build_network_text(recipe: TownRecipe, geometry: StreetGeometry | None = None) -> str:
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
        if geometry is not None:
            apply_street_geometry(geometry, recipe.seed, nodes_tree.getroot(), edges_tree.getroot())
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
    return _build_cached(load_recipe(name), None, force)


def build_generated_town(town: str, force: bool = False) -> Path:
    """Return the cached network of a `gen:<family>:<seed>` town, building it if missing."""
    recipe, geometry = generated_recipe(town)
    return _build_cached(recipe, geometry, force)


def _build_cached(recipe: TownRecipe, geometry: StreetGeometry | None, force: bool) -> Path:
    name = recipe.name
    path = recipe_network_path(recipe)
    if path.is_file() and not force and is_intact(path):
        return path
    write_built_network(path, build_network_text(recipe, geometry).encode())
    for stale in path.parent.glob(f"{name}-*.net.xml"):
        if stale != path:
            stale.unlink(missing_ok=True)
            stale.with_name(f"{stale.name}.sha256").unlink(missing_ok=True)
    return path
