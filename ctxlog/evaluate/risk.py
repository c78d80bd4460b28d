"""The failure-risk model (ctxlog.analysis.risk) on a campaign: fitted and scored without leakage.

A :class:`~ctxlog.analysis.risk.FailureRisk` learns from runs' outcomes which violations lead to
a failure. Scoring it on the runs it was fitted on would be circular, so the campaign's runs are
split **by subject** (the surgeon whose demonstration the fault was injected into): for each
subject, a risk model is fitted on the runs of the other subjects (all scenarios and the
fault-free controls, simulator truth with failure types) and raises the alarms of the held-out
subject's runs. The alarm times replace "first violation" in the study's tables
(:func:`ctxlog.evaluate.report.outcomes`), so the rows compare like with like.

:func:`fit_final` fits one model on every run, the file to give ``ctxlog annotate --risk``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import CtxlogError
from ..log import Key
from . import analyzer
from .results import RunResult, run_margins

DEFAULT_PARAMS: dict[str, Any] = {"max_depth": 2, "min_samples_leaf": 2, Key.DECODING: "causal"}


def _usable(results: Sequence[RunResult], margin: str, model: str | None) -> list[RunResult]:
    return [r for r in results if not r.error and margin in run_margins(r, model) and r.truth.available]


def _violations(runs: Sequence[RunResult], margin: str, model: str | None) -> dict[str, list[Any]]:
    """Run id -> its causal violations at ``margin`` (converted once per run)."""
    return {r.run_id: analyzer.violations_of(run_margins(r, model)[margin]) for r in runs}


def _fit(runs: Sequence[RunResult], viols: dict[str, list[Any]], params: dict[str, Any]) -> Any:
    from ..analysis.risk import FailureRisk

    return FailureRisk(**params).fit([viols[r.run_id] for r in runs], [r.truth.t_ns for r in runs],
                                     [r.truth.type for r in runs])


@dataclass
class RiskCV:
    """Cross-validated alarms of one (model, margin): run id -> alarm time (ns) or None."""

    margin: str
    model: str | None
    alarms: dict[str, int | None]
    failure: dict[str, str]  # run id -> failure type the alarm predicted ("" if none)
    rules: dict[str, list[str]] = field(default_factory=dict)  # held-out subject -> rules used

    def to_dict(self) -> dict[str, Any]:
        return {"margin": self.margin, "model": self.model, "alarms": self.alarms, "failure": self.failure,
                "rules": self.rules}


def cross_validate(results: Sequence[RunResult], margin: str, model: str | None = None,
                   params: dict[str, Any] | None = None) -> RiskCV:
    """Leave-one-subject-out alarms of the failure-risk model for ``margin`` (and campaign model)."""
    params = {**DEFAULT_PARAMS, **(params or {})}
    runs = _usable(results, margin, model)
    viols = _violations(runs, margin, model)
    subjects = sorted({r.subject for r in runs})
    cv = RiskCV(margin, model, {}, {})
    for s in subjects:
        train = [r for r in runs if r.subject != s]
        test = [r for r in runs if r.subject == s]
        fr = _fit(train, viols, params)
        cv.rules[s] = fr.to_dict()["rules_text"]
        for r in test:
            a = fr.alarm(viols[r.run_id])
            cv.alarms[r.run_id] = None if a is None else a.t_ns
            cv.failure[r.run_id] = "" if a is None else a.failure
    return cv


def _model_shas(runs: Sequence[RunResult], model: str | None) -> list[str]:
    """Content hashes (ContextModel.sha256) of the context models the runs were annotated with."""
    paths = sorted({r.model if model is None else r.extra_models.get(model, "") for r in runs} - {""})
    out = []
    for p in paths:
        try:
            out.append(analyzer.load(p).sha256)
        except CtxlogError:  # a model file that moved or is unreadable: the risk model records no hash
            continue
    return out


def fit_final(results: Sequence[RunResult], margin: str, model: str | None = None,
              params: dict[str, Any] | None = None) -> Any:
    """One failure-risk model fitted on every usable run of ``margin``, bound to the context
    model(s) and the margin the runs were annotated with."""
    runs = _usable(results, margin, model)
    fr = _fit(runs, _violations(runs, margin, model), {**DEFAULT_PARAMS, **(params or {})})
    fr.context_ = {"margin": margin, "model_sha256": _model_shas(runs, model), "runs": len(runs),
                   "scenarios": sorted({r.scenario for r in runs})}
    return fr


__all__ = ["DEFAULT_PARAMS", "RiskCV", "cross_validate", "fit_final"]
