"""The files ctxlog wrote at 9282dbf, before the decoding of the context (offline / causal) was
keyed ``decoding`` instead of ``path`` (tests/data/before_decoding/README.md), and what that
code's readers saw in them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

DATA = Path(__file__).parent / "data" / "before_decoding"
LOG = DATA / "F1_cut.annotated.mcap"  # annotated at 9282dbf: its /ctxlog/ events say "path"
INDEX_V1 = DATA / "audit_v1.sqlite"
RISK_FORMAT1 = DATA / "risk_format1.json"
RUNS = sorted((DATA / "runs").glob("*.json"))  # campaign result format 2
LOG_SEEN = json.loads((DATA / "F1_cut.expected.json").read_text())  # what 9282dbf read in LOG
SEEN = json.loads((DATA / "expected.json").read_text())  # ... in the index, the runs, the risk file


def renamed(x: Any) -> Any:
    """``x`` (what the former readers returned) with every key ``path`` whose value is a decoding
    (offline, causal or the risk-graded rows' name) named ``decoding``: what the readers return now."""
    if isinstance(x, dict):
        return {("decoding" if k == "path" and isinstance(v, str) and v.startswith(("offline", "causal"))
                 else k): renamed(v) for k, v in x.items()}
    return [renamed(v) for v in x] if isinstance(x, list) else x


def column_renamed(columns: list[str]) -> list[str]:
    return ["decoding" if c == "path" else c for c in columns]


def copy_index(tmp_path: Path) -> Path:
    """A copy of the version-1 index to open (opening migrates it; the fixture stays as written)."""
    dst = tmp_path / "audit.sqlite"
    shutil.copyfile(INDEX_V1, dst)
    return dst
