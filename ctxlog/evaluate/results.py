"""Campaign results as typed records: the layer under both the reports (:mod:`.report`) and the
failure-risk cross-validation (:mod:`.risk`), which read the same run results.

A run's result file (``<campaign>/runs/<run_id>.json``) is written by
:func:`ctxlog.evaluate.campaign.execute_run`; :meth:`RunResult.from_json` reads every format
ctxlog has written (see :data:`RESULT_FORMAT`; older ones are migrated as they are read) and
:meth:`RunResult.to_json` writes the current one.
The per-margin annotate summaries (``margins``) stay plain JSON objects: they are
:func:`ctxlog.evaluate.analyzer.annotate`'s output, read by key where they are scored.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from ..errors import InputError
from ..log import with_decoding

# 1: summaries without the causal violations' steps; 2: with them (the failure-risk model);
# 3: their violations and times to react name their decoding "decoding" (formerly "path")
RESULT_FORMAT = 3


def _summary_of_format(m: Any, fmt: int) -> Any:
    """One annotate summary (:func:`ctxlog.evaluate.analyzer.annotate`) in the current format:
    before format 3, the decoding of each violation and time to react is keyed ``path``."""
    if fmt >= 3 or not isinstance(m, dict):
        return m
    m = dict(m)
    if isinstance(m.get("causal_violations"), list):
        m["causal_violations"] = [with_decoding(v) if isinstance(v, dict) else v for v in m["causal_violations"]]
    if isinstance(m.get("time_to_react"), list):
        m["time_to_react"] = [
            {**with_decoding(t), **({"violation": with_decoding(t["violation"])}
                                    if isinstance(t.get("violation"), dict) else {})}
            if isinstance(t, dict) else t for t in m["time_to_react"]]
    return m


@dataclass
class Truth:
    """The simulator's ground truth of a run's log (``/truth/events``): the first failure."""

    available: bool  # the log has /truth/events
    failure: bool
    type: str = ""
    t_ns: int | None = None  # first failure time, ns on the log clock
    events: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Truth:
        return cls(bool(doc.get("available", False)), bool(doc.get("failure", False)), str(doc.get("type", "")),
                   None if doc.get("t_ns") is None else int(doc["t_ns"]), list(doc.get("events") or []))


@dataclass
class FaultWindow:
    """Where ``inject`` placed a run's fault (ns on the log clock)."""

    start_ns: int
    end_ns: int
    subtask: int | None = None
    subtask_name: str = ""
    consequences: str = ""
    samples_changed: int = 0

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> FaultWindow:
        return cls(int(doc["start_ns"]), int(doc["end_ns"]),
                   None if doc.get("subtask") is None else int(doc["subtask"]), str(doc.get("subtask_name", "")),
                   str(doc.get("consequences", "")), int(doc.get("samples_changed", 0)))


@dataclass
class RunResult:
    """One campaign run: what was run (log, scenario, fault, models) and what came out (the
    truth, the fault window, the annotate summary per model and margin, or the error)."""

    run_id: str
    scenario: str
    subject: str = ""
    log: str = ""
    fault: dict[str, Any] | None = None  # FaultSpec.to_dict(); None for a fault-free control run
    model: str = ""  # model file
    model_name: str = ""
    extra_models: dict[str, str] = field(default_factory=dict)  # name -> model file
    error: str | None = None
    truth: Truth = field(default_factory=lambda: Truth(False, False))
    window: FaultWindow | None = None
    margins: dict[str, dict[str, Any]] = field(default_factory=dict)  # margin -> annotate summary
    by_model: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)  # model -> margin -> summary
    faulty_log: str = ""
    annotated_log: str = ""
    seconds: float = 0.0
    format: int = RESULT_FORMAT
    spec: dict[str, Any] = field(default_factory=dict)  # the rest of the run spec, as written

    @classmethod
    def from_json(cls, doc: dict[str, Any], where: str = "campaign result") -> RunResult:
        """A result file's JSON object, of any format ctxlog has written: format 1 (no causal
        violation steps) and 2 (decodings keyed ``path``) load too, migrated to the current one."""
        if not isinstance(doc, dict) or "run_id" not in doc or "scenario" not in doc:
            raise InputError(f"{where}: not a campaign run result (expected a JSON object with run_id, scenario)")
        fmt = int(doc.get("format", 1))
        if fmt > RESULT_FORMAT:
            raise InputError(f"{where}: result format {fmt} is newer than this ctxlog reads "
                             f"({RESULT_FORMAT}); upgrade ctxlog")
        known = {f for f in cls.__dataclass_fields__ if f != "spec"}
        margins = doc.get("margins")
        return cls(
            run_id=str(doc["run_id"]), scenario=str(doc["scenario"]), subject=str(doc.get("subject", "")),
            log=str(doc.get("log", "")), fault=doc.get("fault"), model=str(doc.get("model", "")),
            model_name=str(doc.get("model_name", "")), extra_models=dict(doc.get("extra_models") or {}),
            error=doc.get("error"), truth=Truth.from_json(doc.get("truth") or {}),
            window=FaultWindow.from_json(doc["window"]) if doc.get("window") else None,
            # before a run has annotated, "margins" is the spec's list of margins
            margins={k: _summary_of_format(m, fmt) for k, m in margins.items()} if isinstance(margins, dict) else {},
            by_model={k: {mk: _summary_of_format(m, fmt) for mk, m in dict(v).items()}
                      for k, v in (doc.get("by_model") or {}).items()},
            faulty_log=str(doc.get("faulty_log", "")), annotated_log=str(doc.get("annotated_log", "")),
            seconds=float(doc.get("seconds", 0.0)), format=fmt,
            spec={k: v for k, v in doc.items() if k not in known})

    def to_json(self) -> dict[str, Any]:
        """The result file's JSON object (the current format)."""
        doc = asdict(self)
        spec = doc.pop("spec")
        doc["format"] = RESULT_FORMAT
        return {**spec, **doc}

    def summaries(self, model: str | None = None) -> dict[str, dict[str, Any]]:
        """The annotate summaries per margin for ``model`` (None: the campaign's primary)."""
        return self.margins if model is None else self.by_model.get(model) or {}


def run_margins(r: RunResult, model: str | None) -> dict[str, Any]:
    """A run's annotate summaries per margin, for ``model`` (None: the campaign's primary)."""
    return r.summaries(model)


def models_of(results: Sequence[RunResult]) -> list[str]:
    """Model names in campaign results, the primary model first."""
    return list(dict.fromkeys(m for r in results for m in r.by_model))


def scenarios_of(results: Sequence[RunResult]) -> list[str]:
    """Scenario names, the fault-free control ("none") last."""
    return sorted(dict.fromkeys(r.scenario for r in results), key=lambda s: (s == "none", s))


def margins_of(results: Sequence[RunResult]) -> list[str]:
    """Margins in campaign results, in the order the runs give them."""
    return list(dict.fromkeys(m for r in results for m in r.margins))
