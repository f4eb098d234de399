"""Built-in towns and network files: resolve a town name or a path to a SUMO network."""

from __future__ import annotations

import gzip
from pathlib import Path

from logs.errors import PribootError
from priboot.route_defaults import DEFAULT_TOWN
from priboot.towns.cache import cached_town_path, generated_town_path, is_intact
from priboot.towns.generated import is_generated, parse_generated
from priboot.towns.recipe import load_recipe, recipe_names
from priboot.towns.sumo_networks import is_sumo_network, sumo_network

NETWORK_SUFFIXES = (".net.xml", ".net.xml.gz")

__all__ = [
    "DEFAULT_TOWN",
    "cached_town_path",
    "check_town",
    "load_recipe",
    "network_path",
    "recipe_names",
    "town_name",
]


def absolute_town(source: str) -> str:
    """A built-in town name as it is; a network path made absolute (workers may run elsewhere)."""
    if source in recipe_names() or not is_network_path(source):
        return source
    return str(Path(source).resolve())


def is_network_path(town: str) -> bool:
    if is_sumo_network(town) or is_generated(town):
        return False
    return town.endswith(NETWORK_SUFFIXES) or "/" in town or Path(town).is_file()


def check_town(town: str) -> None:
    """A one-line error unless `town` names a town: built-in, `sumo:<name>`, or a network file."""
    if is_sumo_network(town):
        sumo_network(town)
    elif is_generated(town):
        parse_generated(town)
    elif is_network_path(town):
        _check_sumo_network(Path(town).expanduser())
    elif town not in recipe_names():
        load_recipe(town)  # raises: unknown town, with the known ones


def _check_sumo_network(path: Path) -> None:
    if not path.is_file():
        raise PribootError(f"network file {path} does not exist")
    try:
        opener = gzip.open if path.name.endswith(".gz") else open
        with opener(path, "rb") as f:
            head = f.read(4096)
    except OSError as exc:
        raise PribootError(f"network file {path} cannot be read: {exc}") from None
    if b"<net " not in head and b"<net>" not in head:
        raise PribootError(f"{path} is not a SUMO network file (no <net> element at its start)")


def network_path(town: str) -> Path:
    """A built-in town name (built on first use), `sumo:<name>`, or a path to a .net.xml(.gz) file."""
    if is_sumo_network(town):
        return sumo_network(town).path
    if is_network_path(town):
        path = Path(town).expanduser()
        _check_sumo_network(path)
        return path
    path = generated_town_path(town) if is_generated(town) else cached_town_path(town)
    if path.is_file() and is_intact(path):  # a damaged cached network is built again
        return path
    # Built on first use only: loading a town that is already built imports no build pipeline.
    from priboot.towns.build import build_generated_town, build_town

    return build_generated_town(town) if is_generated(town) else build_town(town)


def town_name(town: str) -> str:
    """Short name: the built-in name, the SUMO network's, or the network file's name without its suffix."""
    if is_sumo_network(town):
        return town.removeprefix("sumo:")
    if is_generated(town):
        family, seed = parse_generated(town)
        return f"gen-{family}-{seed}"
    if not is_network_path(town):
        return town
    name = Path(town).name
    for suffix in NETWORK_SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name
