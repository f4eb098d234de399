"""Expert checkpoints: plain tensors and values, loaded without executing code (`weights_only`).

A checkpoint carries: format and format version, the priboot version that wrote it, the BEV
config and model config it was trained with, the state dict, the training data (log names and
sha256), training arguments, the loss curves, and metrics at save time.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

import numpy as np
import torch

from logs.atomic import write_atomically, zip_damage
from logs.errors import PribootError
from logs.outputs import OutputKind, starts_with
from priboot import __version__
from priboot.bev.config import BevConfig
from priboot.expert.model import ExpertNet, ModelConfig

FORMAT = "priboot-expert"
FORMAT_VERSION = 2  # 2: the path as lateral offsets from the route (priboot.expert.path), measurements v2
DEFAULT_CHECKPOINT = Path(__file__).with_name("default.pt")


def checkpoint_sha256(path: Path | str | None = None) -> str:
    """The SHA-256 (hex) of a checkpoint file (None: the shipped one): what names a model."""
    path = Path(path) if path else DEFAULT_CHECKPOINT
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise PribootError(f"checkpoint {path}: {exc.strerror}") from None


def _plain(value: Any) -> Any:
    """Only what `weights_only` loading accepts: numpy scalars and arrays become Python values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value


def save_checkpoint(path: Path, model: ExpertNet, bev: BevConfig, extra: dict[str, Any]) -> None:
    data = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "priboot_version": __version__,
        "bev_config": bev.to_dict(),
        "model_config": model.config.to_dict(),
        **_plain(extra),
        "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
    }
    buffer = io.BytesIO()
    torch.save(data, buffer)
    write_atomically(Path(path), buffer.getvalue())


def _major_minor(version: str) -> tuple[int, int]:
    try:
        major, minor = version.split(".")[:2]
        return int(major), int(minor)
    except ValueError:
        return (999, 999)


_ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive


def _read_record(path: Path) -> dict[str, Any]:
    """The checkpoint's record (plain values and tensors, no code run), or a one-line error."""
    if not path.is_file():
        hint = " (the shipped checkpoint is missing: reinstall priboot)" if path == DEFAULT_CHECKPOINT else ""
        raise PribootError(f"checkpoint {path} does not exist{hint}")
    if not starts_with(path, _ZIP_MAGIC):
        raise PribootError(f"checkpoint {path} is not a torch checkpoint (a zip archive written by torch.save)")
    damage = zip_damage(path)
    if damage is not None:
        raise PribootError(f"checkpoint {path} is damaged: {damage}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a damaged archive raises anything from KeyError to RuntimeError
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PribootError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {reason})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise PribootError(f"{path} is not a priboot expert checkpoint")
    return data


def _is_checkpoint(path: Path) -> bool:
    try:
        _read_record(path)
    except PribootError:
        return False
    return True


CHECKPOINT = OutputKind("a priboot expert checkpoint (.pt)", _is_checkpoint)


RECORD_KEYS = ("format", "format_version", "priboot_version", "bev_config", "model_config", "state_dict")


def record_extra(record: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint record's own fields (training data, metrics, arguments...): what a copy of it
    with other weights or settings carries over (save_checkpoint writes the rest)."""
    return {k: v for k, v in record.items() if k not in RECORD_KEYS}


def load_checkpoint(path: Path | str | None = None) -> tuple[ExpertNet, BevConfig, dict[str, Any]]:
    """(model in eval mode, its BEV config, the whole checkpoint record). None: the shipped one."""
    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    data = _read_record(path)
    if data.get("format_version") != FORMAT_VERSION:
        older = " (a network of time-indexed waypoints: retrain it with priboot train)" if data.get(
            "format_version") == 1 else ""  # fmt: skip
        raise PribootError(f"checkpoint {path} has format version {data.get('format_version')}; this priboot reads "
                           f"{FORMAT_VERSION}{older}")  # fmt: skip
    if _major_minor(str(data.get("priboot_version", ""))) > _major_minor(__version__):
        raise PribootError(
            f"checkpoint {path} was written by priboot {data.get('priboot_version')}, newer than this {__version__}"
        )
    try:
        bev = BevConfig.from_dict(data["bev_config"])
        config = ModelConfig.from_dict(data["model_config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PribootError(f"checkpoint {path}: BEV or model config cannot be served ({exc})") from None
    except PribootError as exc:
        raise PribootError(f"checkpoint {path}: {exc}") from None
    if (len(bev.channels), *bev.size_px) != (config.channels, config.height_px, config.width_px):
        raise PribootError(f"checkpoint {path}: its BEV config {bev.name!r} does not match its model's input")
    model = ExpertNet(config)
    try:
        model.load_state_dict(data["state_dict"])
    except (KeyError, RuntimeError) as exc:
        raise PribootError(f"checkpoint {path}: weights do not fit the model ({str(exc).splitlines()[0]})") from None
    model.eval()
    return model, bev, data
