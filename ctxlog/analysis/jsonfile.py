"""The analysis' JSON files (context models, failure-risk models): reading them with one set of
errors, and large numeric arrays stored as base64 text inside them.

A packed array is ``{"dtype": "<f8" | "<i8", "base64": "..."}``: the array's bytes, little-endian
float64 or int64, in base64 (RFC 4648). Encoding and parsing it copies bytes, where a JSON list
writes and parses every number as decimal text (``repr`` of ~46,000 tree floats takes ~35 ms).
The values are the same bits either way.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ModelError

PACKED_DTYPES = ("<f8", "<i8")  # float64, int64, little-endian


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


def pack_array(a: np.ndarray, dtype: str) -> dict[str, str]:
    """The 1-D array ``a`` as a packed array of ``dtype`` (one of :data:`PACKED_DTYPES`)."""
    if dtype not in PACKED_DTYPES:
        raise ValueError(f"packed arrays are {PACKED_DTYPES}, not {dtype!r}")
    data = np.ascontiguousarray(np.asarray(a).reshape(-1), np.dtype(dtype)).tobytes()
    return {"dtype": dtype, "base64": base64.b64encode(data).decode("ascii")}


def unpack_array(doc: Any, dtype: str, where: str) -> np.ndarray:
    """An array of ``dtype`` (native byte order) from a packed array (1-D), or from a JSON list of
    numbers as it is nested (files written before arrays were packed; the caller checks the
    shape); a ModelError naming ``where`` otherwise."""
    want = np.dtype(dtype).newbyteorder("=")
    if isinstance(doc, list):
        try:
            return np.asarray(doc, want)
        except (TypeError, ValueError) as err:
            raise ModelError(f"{where}: expected a list of numbers: {err}") from None
    if not isinstance(doc, dict) or doc.get("dtype") != dtype or not isinstance(doc.get("base64"), str):
        raise ModelError(f"{where}: expected a list of numbers or a packed array "
                         f'{{"dtype": "{dtype}", "base64": ...}}')
    try:
        raw = base64.b64decode(doc["base64"], validate=True)
    except (binascii.Error, ValueError) as err:
        raise ModelError(f"{where}: packed array: not base64 text ({err})") from None
    if len(raw) % want.itemsize:
        raise ModelError(f"{where}: packed array of {len(raw)} bytes, not a whole number of {dtype} values")
    return np.frombuffer(raw, np.dtype(dtype)).astype(want)


__all__ = ["PACKED_DTYPES", "pack_array", "read_json", "unpack_array"]
