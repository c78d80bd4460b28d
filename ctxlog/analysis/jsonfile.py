"""Reading the analysis' JSON files (context models, failure-risk models) with one set of errors."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import ModelError


def read_json(path: str | os.PathLike[str], what: str) -> Any:
    """The parsed JSON of ``path``; a ModelError naming the file and what was wrong otherwise
    (``what``: the kind of file expected, e.g. "model", "risk model")."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelError(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise ModelError(f"{path}: is a directory, expected a {what} file (JSON)") from None
    except PermissionError as err:
        raise ModelError(f"{path}: cannot read the {what} file ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise ModelError(f"{path}: byte {err.start}: not UTF-8 text; expected a {what} file (JSON)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ModelError(f"{path}: line {err.lineno}: not valid JSON ({err.msg}); expected a {what} file") from None
    except RecursionError:
        raise ModelError(f"{path}: JSON nested too deeply; expected a {what} file") from None


__all__ = ["read_json"]
