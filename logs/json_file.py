"""Reading a JSON file a user names: one-line errors that say which file and what is wrong."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from logs.errors import PribootError


def read_json(path: Path | str, what: str) -> Any:
    """The parsed content of `path`; `what` names the file in errors ("results file", ...)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise PribootError(f"{what} {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PribootError(f"{what} {path} cannot be read as JSON: {exc}") from None
