"""Command-line options made from a config dataclass's fields: a field with a `help` in its
metadata becomes `--its-name`, typed and defaulted by the field, so a default lives in one place."""

from __future__ import annotations

import argparse
from dataclasses import MISSING, field, fields
from typing import Any


def option(default: Any, help_text: str) -> Any:
    """A config field the command line offers as --its-name, with this help."""
    return field(default=default, metadata={"help": help_text})


def _shown(value: object) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def add_field_options(parser: argparse.ArgumentParser, config: type) -> None:
    """An option per field of `config` that has a `help`, in field order."""
    for f in fields(config):
        if "help" not in f.metadata or f.default is MISSING:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default,
                                help=f"{f.metadata['help']} (default {'on' if f.default else 'off'})")  # fmt: skip
        else:
            parser.add_argument(flag, type=type(f.default), default=f.default,
                                help=f"{f.metadata['help']} (default {_shown(f.default)})")  # fmt: skip


def field_values(args: argparse.Namespace, config: type) -> dict[str, Any]:
    """The parsed values of the options `add_field_options` made, by field name."""
    return {f.name: getattr(args, f.name) for f in fields(config) if "help" in f.metadata and f.default is not MISSING}
