"""Where a built-in or generated town's network lies once built: the cache lookup, without the
build pipeline (netgenerate, netconvert), so that loading a built town imports none of it."""

from __future__ import annotations

import hashlib
import os
import subprocess
from functools import cache
from pathlib import Path

import sumo

from logs.atomic import write_atomically
from priboot.paths import cache_dir
from priboot.towns.generated import generated_recipe
from priboot.towns.recipe import TownRecipe, load_recipe

# Bump when the build pipeline (build.py) changes what a recipe produces.
PIPELINE_VERSION = "2"  # 2: 8 m junction corner radius (cars no longer sweep sidewalk corners)


def sumo_tool(name: str) -> str:
    return str(Path(sumo.SUMO_HOME) / "bin" / name)


def sumo_env() -> dict[str, str]:
    return {**os.environ, "SUMO_HOME": str(sumo.SUMO_HOME)}


@cache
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
    """Where built-in town `name`'s network lies once built (the file may not exist yet)."""
    return recipe_network_path(load_recipe(name))


def generated_town_path(town: str) -> Path:
    """Where `gen:<family>:<seed>`'s network lies once built."""
    return recipe_network_path(generated_recipe(town)[0])


def recipe_network_path(recipe: TownRecipe) -> Path:
    return town_cache_dir() / f"{recipe.name}-{recipe_key(recipe)}.net.xml"


def _digest_path(network: Path) -> Path:
    return network.with_name(f"{network.name}.sha256")


def write_built_network(path: Path, data: bytes) -> None:
    """A built network into the cache, with its SHA-256 beside it (what `is_intact` checks)."""
    write_atomically(path, data)
    write_atomically(_digest_path(path), hashlib.sha256(data).hexdigest().encode())


def is_intact(network: Path) -> bool:
    """A cached network whose bytes still have the SHA-256 written beside them when it was built
    (a network cached before digests were kept, with none beside it, counts as intact)."""
    digest = _digest_path(network)
    try:
        expected = digest.read_text().strip()
    except FileNotFoundError:
        return network.is_file()
    except OSError:
        return False
    try:
        return hashlib.sha256(network.read_bytes()).hexdigest() == expected
    except OSError:
        return False
