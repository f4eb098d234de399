"""Reading a JSON file a user names: one-line errors that say which file and what is wrong."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from logs.errors import PribootError
from logs.outputs import OutputKind


def read_json(path: Path | str, what: str) -> Any:
    """The parsed content of `path`; `what` names the file in errors ("results file", ...)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise PribootError(f"{what} {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PribootError(f"{what} {path} cannot be read as JSON: {exc}") from None


def json_kind(what: str, is_document: Callable[[Any], bool]) -> OutputKind:
    """The output kind of JSON files that `is_document` recognises by their parsed content
    (what `--overwrite` may replace: `logs.outputs`)."""

    def recognise(path: Path) -> bool:
        try:
            return bool(is_document(read_json(path, what)))
        except PribootError:
            return False

    return OutputKind(what, recognise)
