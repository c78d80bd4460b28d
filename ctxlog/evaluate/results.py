"""Reading campaign results: the layer under both the reports (:mod:`.report`) and the
failure-risk cross-validation (:mod:`.risk`), which read the same run results."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def run_margins(r: dict[str, Any], model: str | None) -> dict[str, Any]:
    """A run's annotate summaries per margin, for ``model`` (None: the campaign's primary)."""
    if model is None:
        return r.get("margins") or {}
    return (r.get("by_model") or {}).get(model) or {}


def models_of(results: Sequence[dict[str, Any]]) -> list[str]:
    """Model names in campaign results, the primary model first."""
    seen: list[str] = []
    for r in results:
        for m in r.get("by_model") or {}:
            if m not in seen:
                seen.append(m)
    return seen


def scenarios_of(results: Sequence[dict[str, Any]]) -> list[str]:
    seen: list[str] = []
    for r in results:
        if r["scenario"] not in seen:
            seen.append(r["scenario"])
    return sorted(seen, key=lambda s: (s == "none", s))


def margins_of(results: Sequence[dict[str, Any]]) -> list[str]:
    seen: list[str] = []
    for r in results:
        for m in r.get("margins") or {}:
            if m not in seen:
                seen.append(m)
    return seen
