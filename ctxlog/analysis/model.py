"""The model file: learning from fault-free demonstrations, JSON persistence, loading.

A model file is versioned JSON (``allow_nan=False``, no pickle), human-readable but for the
boosted trees' node arrays, which it stores packed (base64 of their int64 / float64 bytes,
:func:`~ctxlog.analysis.jsonfile.pack_array`: the same bits, packed in ~3 ms where
their ~46,000 numbers as decimal text take ~35 ms to write)::

    {"format": 7, "kind": "ctxlog.ContextModel", "ctxlog_version": "...",
     "params": {"method", "margins", "persistence_ms", "vision", ...},
     "state": {"label_kind", "subtasks": {id: name}, "reference_transitions": {"sequence", "fractions"},
               "segmenter": {...}, "constraints": {... "stats_": [S][F][9], "edges_": ...},
               "calibration": {"margins", "false_alarm_rate": {"offline", "causal", "any"},
                               "default_margin_sd", "loo_overlap", ...},  # Calibration
               "vision": {"camera", "rate_hz", "reference_track", "dtw_threshold", ...} | null},
     "provenance": {"inputs": [{"path", "sha256", "bytes"}], "created_utc"}}

``learn`` calibrates the margins by leaving each demonstration out in turn (with >= 3 subjects,
together with its subject's other demonstrations): the segmenter and the constraints are
refitted without it, the held-out log is segmented (offline and causal) and checked at every
margin of the grid; the false-alarm rate of a margin is the fraction of held-out fault-free logs
with at least one violation (stored per decoding, and per parameter). ``--margin auto`` (the
default) applies, per decoding and ``arm.parameter``, ``1.5 x`` the smallest alarm-free margin
``+ 0.5`` sd; ``default_margin_sd`` is the smallest *uniform* margin free of false alarms.

The calibration also stores the boundary rule's inputs (``boundary_rule``,
``transition_windows`` per decoding, ``subtask_duration_s``; see :mod:`ctxlog.analysis.violations`).
The false-alarm rates are measured with windows computed without the held-out subject's own
boundary errors (nested), the stored windows use every fold.

Format 1 (before the constraints' state became arrays) still loads: the constraints are migrated
to the arrays and :meth:`Calibration.from_json` gives keys older files lack the former rules
(no ``boundary_rule``: the fixed-tolerance rule with the neighbour's whole envelope). Files of
formats 1 to 5 keep the sha256 of their own compact JSON as :attr:`ContextModel.read_sha256` (the
identity the code that wrote them gave them; risk models fitted on their annotations record it).

A model's JSON and sha256 follow its current content (:meth:`ContextModel.compact_json`): the last
encoding is reused while the content is exactly the one it encodes, which costs ~3 ms against
~15-20 ms to encode learn's default model.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ModelError
from ..log import Analysis, LogReader, Topic, write_text_atomic
from .constraints import DEFAULT_PARAMETERS, SubtaskConstraints
from .errors import ExecutionalErrorDetector, safe_labels
from .features import (
    UNLABELLED,
    Track,
    frame_features,
    labels_of,
    load_track,
    sha256_file,
    with_jaw_joints,
)
from .jsonfile import read_json
from .labelcheck import shared_boundaries
from .segment import (
    DEFAULT_METHOD,
    MONITOR_PARAMS,
    HSMMSegmenter,
    Segmenter,
    frame_accuracy,
    make_segmenter,
    mean_iou,
    median_durations_s,
    reference_transitions,
    segment_overlap,
    segmenter_from_json,
    signed_transition_errors_s,
    transition_errors_s,
)
from .threads import map_threads, run_beside
from .violations import DEFAULT_PERSISTENCE_MS, DEFAULT_TOLERANCE_MS, detect_violations

FORMAT = 7  # 1: constraints as dicts per feature and subtask, calibration read key by key (migrated);
# 2: the segmenter has no grasper gate (read as an ungated segmenter, as written); 3: no boosted
# emissions (read as the Gaussian ones, as written); 4: no relative features (read without them);
# 5: the boosted trees' node arrays as lists of numbers (read as they are; 6 packs them as base64);
# 6: the segmenter has no ensemble members (read as a single segmenter, as written)
KIND = "ctxlog.ContextModel"
FORMER_RULE = "whole neighbour envelope, fixed window"  # boundary rule of calibrations without one
DEFAULT_MARGINS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0)


DECODINGS = Analysis.DECODINGS  # the calibration's per-decoding keys


@dataclass
class Calibration:
    """What ``learn``'s leave-one-out calibration measured (see the module docstring); the
    ``state.calibration`` object of a model file, read by :meth:`from_json`.

    Margins in sd, durations in s, tolerances and windows in ms; rates are fractions of the
    held-out fault-free logs. Per decoding means ``{"offline": ..., "causal": ...}``.
    """

    margins: list[float]  # the margin grid measured
    false_alarm_rate: dict[str, list[float]] | None = None  # per decoding and "any": one rate per margin
    default_margin_sd: float = 1.0  # the smallest uniform margin free of false alarms
    uniform_margin_free_of_alarms: bool = True
    per_parameter: dict[str, dict[str, float]] = field(default_factory=dict)  # decoding -> arm.parameter -> k
    per_parameter_false_alarm_rate: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    safety: float | None = None
    tolerance_ms: dict[str, float] = field(default_factory=lambda: dict.fromkeys(DECODINGS, 300.0))
    boundary_rule: str | None = None  # None: the former rule (the neighbour's whole envelope, fixed window)
    transition_windows: dict[str, dict[str, dict[str, Any]]] | None = None  # decoding -> "a->b" -> window
    subtask_duration_s: dict[int, dict[str, float]] = field(default_factory=dict)  # id -> median, min, max
    window_cap_frac: float | None = None
    folds: str | None = None
    held_out_logs: list[str] = field(default_factory=list)
    loo_overlap: float | None = None
    note: str = ""
    segmentation: dict[str, Any] | None = None  # held-out segmentation figures per segmenter
    # clips with executional-error labels used / left out, and the labelled logs without such labels
    # (every clip of theirs taken as error-free): see _error_clip_counts
    error_labels: dict[str, Any] | None = None
    # a segmenter parameter learn chose by leave one subject out over the training subjects
    # (``--segment-normalize auto``): {"parameter", "values", "causal_overlap" (one per value), "chosen"}
    segmenter_choice: dict[str, Any] | None = None
    # pairs of training logs whose label boundaries nearly coincide (a copied transcription,
    # ctxlog.analysis.labelcheck): {"a", "b" (file names), "shared" (fraction), "boundaries" [2], "message"}
    label_copies: list[dict[str, Any]] | None = None

    @property
    def edges(self) -> bool:
        """The boundary rule with edge envelopes and per-transition windows (False: the former rule)."""
        return self.boundary_rule is not None

    @property
    def rule(self) -> str:
        """The boundary rule's name, as the annotation metadata states it."""
        return self.boundary_rule if self.boundary_rule is not None else FORMER_RULE

    @property
    def min_duration_s(self) -> dict[int, float] | None:
        """Shortest demonstrated duration (s) of each subtask (None: not calibrated)."""
        return {k: float(v["min"]) for k, v in self.subtask_duration_s.items()} or None

    def to_json(self) -> dict[str, Any]:
        """The JSON object (keys in field order; optional keys left out while unset)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "subtask_duration_s":
                v = {str(k): x for k, x in v.items()}
            if v is None and f.name not in ("false_alarm_rate",):
                continue
            out[f.name] = v
        return out

    @classmethod
    def from_json(cls, doc: dict[str, Any], *, tolerance_ms: float | None = None) -> Calibration:
        """Read a calibration object. Older model files (format 1) are migrated to what the
        former code applied for a missing key: ``tolerance_ms`` absent or a single number
        -> ``tolerance_ms`` (the model's ``params.tolerance_ms``, else 300 ms) on both decodings, a
        decoding missing from it 300 ms; no ``boundary_rule`` -> the former rule; no
        ``subtask_duration_s`` -> no overstay rule; no ``default_margin_sd`` -> 1 sd."""
        d = dict(doc)
        tol = d.pop("tolerance_ms", None)
        if isinstance(tol, dict):
            tols = {p: float(tol.get(p, 300.0)) for p in DECODINGS}
        else:
            tols = dict.fromkeys(DECODINGS, float(300.0 if tolerance_ms is None else tolerance_ms))
        known = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        kw["margins"] = [float(m) for m in d.get("margins", [])]
        kw["default_margin_sd"] = float(d.get("default_margin_sd", 1.0))
        kw["per_parameter"] = {p: {k: float(x) for k, x in m.items()} for p, m in (d.get("per_parameter") or {}).items()}
        kw["subtask_duration_s"] = {int(k): dict(v) for k, v in (d.get("subtask_duration_s") or {}).items()
                                    if isinstance(v, dict)}
        return cls(**{**kw, "tolerance_ms": tols})


@dataclass
class ContextModel:
    """Everything ``ctxlog annotate`` needs, learned from fault-free demonstrations."""

    params: dict[str, Any]
    label_kind: str
    subtasks: dict[int, str]
    reference: dict[str, Any]
    segmenter: Segmenter
    constraints: SubtaskConstraints
    calibration: Calibration
    vision: dict[str, Any] | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    errors: ExecutionalErrorDetector | None = None  # learned when the logs carry /labels/error
    source: str = field(default="", compare=False)  # the file it was read from (not stored in it)
    # sha256 of an older format's file (1 to 5) as compact JSON, the model's sha256 as the code that
    # wrote it computed it
    # (risk models fitted on its annotations record that one)
    read_sha256: str = field(default="", compare=False)
    # the last compact encoding: (the pickle of the content it encodes, the text, its sha256)
    _compact: tuple[bytes, str, str] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def default_margin_sd(self) -> float:
        """The smallest uniform margin (sd) free of false alarms in the calibration."""
        return self.calibration.default_margin_sd

    def auto_margin(self, decoding: str = "offline") -> float | dict[str, float]:
        """What ``--margin auto`` applies on ``decoding`` (sd): per-parameter calibrated margins
        when available, else the smallest uniform margin free of false alarms."""
        per = self.calibration.per_parameter.get(decoding) or {}
        return {k: float(v) for k, v in per.items()} if per else self.default_margin_sd

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "kind": KIND, "ctxlog_version": __version__, "params": self.params,
                "state": {"label_kind": self.label_kind,
                          "subtasks": {str(k): v for k, v in self.subtasks.items()},
                          "reference_transitions": self.reference,
                          "segmenter": self.segmenter.to_json(),
                          "constraints": self.constraints.to_json(),
                          "calibration": self.calibration.to_json(), "vision": self.vision,
                          **({"error_detector": self.errors.to_json()} if self.errors is not None else {})},
                "provenance": self.provenance}

    def dumps(self, indent: int | None = 1) -> str:
        """The model file's JSON; ``indent=None`` gives the compact form (C encoder, ~10x faster)."""
        return _dumps(self.to_json(), indent)

    @property
    def sha256(self) -> str:
        """sha256 of the model's compact JSON (independent of the file's indentation)."""
        return self.compact_json()[1]

    @property
    def identities(self) -> list[str]:
        """The hashes this model is known by: :attr:`sha256`, and for a model read from a
        file of an older format the sha256 the code that wrote it gave it (see :meth:`FailureRisk.check_context`)."""
        sha = self.sha256
        return [sha] + ([self.read_sha256] if self.read_sha256 and self.read_sha256 != sha else [])

    def compact_json(self) -> tuple[str, str]:
        """(the compact JSON of :meth:`dumps`, its sha256), from the model's current content.

        ``annotate`` attaches the model to every log it writes, and encoding a 1.5 MB model costs
        ~15-20 ms where building its content (:meth:`to_json`) and pickling it costs ~3 ms: so the
        last encoding is kept with the pickle of the content it encodes, a snapshot in memory that
        holds the types, the values bit for bit (``-0.0``, ``1`` against ``1.0`` or ``True``) and
        the key order, everything the JSON text depends on, and it is reused while the content's
        pickle is the same bytes. Any in-place change makes a new encoding; a content whose
        pickle differs without its JSON differing (e.g. a list that appears twice) only encodes
        again. Nothing is pickled to a file."""
        doc = self.to_json()
        key = pickle.dumps(doc, protocol=pickle.HIGHEST_PROTOCOL)
        memo = self._compact  # read once: another thread may replace it meanwhile
        if memo is not None and memo[0] == key:
            return memo[1], memo[2]
        text = _dumps(doc, None)
        sha = hashlib.sha256(text.encode()).hexdigest()
        self._compact = (key, text, sha)
        return text, sha

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write atomically (``path.part`` then rename)."""
        return write_text_atomic(path, self.dumps() + "\n", overwrite=overwrite)

    @classmethod
    def from_json(cls, doc: dict[str, Any], source: str = "<model>") -> ContextModel:
        """The model of a parsed model file: format 7, or an older format migrated (format 1: the
        constraints' dicts to arrays; formats 2-6: what the parts' own ``from_json`` read;
        :meth:`Calibration.from_json`'s defaults for keys older files lack)."""
        if not isinstance(doc, dict) or doc.get("kind") != KIND:
            raise ModelError(f"{source}: not a ctxlog model file (kind {doc.get('kind') if isinstance(doc, dict) else None!r}, "
                             f"expected {KIND!r})")
        if doc.get("format") not in range(1, FORMAT + 1):
            raise ModelError(f"{source}: model format {doc.get('format')!r}, this ctxlog reads formats 1 to {FORMAT}")
        try:
            st = doc["state"]
            params = dict(doc.get("params", {}))
            return cls(params=params, label_kind=st["label_kind"],
                       subtasks={int(k): v for k, v in st["subtasks"].items()},
                       reference=st["reference_transitions"],
                       segmenter=segmenter_from_json(st["segmenter"]),
                       constraints=SubtaskConstraints.from_json(st["constraints"]),
                       calibration=Calibration.from_json(st["calibration"], tolerance_ms=params.get("tolerance_ms")),
                       vision=st.get("vision"), provenance=doc.get("provenance", {}),
                       errors=ExecutionalErrorDetector.from_json(st["error_detector"])
                       if st.get("error_detector") is not None else None)
        except KeyError as err:
            raise ModelError(f"{source}: model file lacks {err}") from err


def _dumps(doc: dict[str, Any], indent: int | None) -> str:
    try:
        return json.dumps(doc, indent=indent, allow_nan=False, separators=None if indent is not None else (",", ":"))
    except ValueError as err:
        raise ModelError(f"model holds a non-finite number ({err}); refusing to write invalid JSON") from err


def load_model(path: str | os.PathLike[str]) -> ContextModel:
    """Read a model file written by ``ctxlog learn``, validated against its schema first
    (:mod:`ctxlog.analysis.modelschema`: the error names the offending key path)."""
    from .modelschema import validate_model

    doc = read_json(path, "model")
    validate_model(doc, str(path))
    try:
        model = ContextModel.from_json(doc, str(path))
        model.source = str(path)
        if doc.get("format") != FORMAT:  # an older format: the identity its writer gave it
            legacy = json.dumps(doc, indent=None, allow_nan=False, separators=(",", ":"))
            model.read_sha256 = hashlib.sha256(legacy.encode()).hexdigest()
        return model
    except ModelError as err:  # errors of the parts (segmenter, constraints) name the file too
        if str(path) in str(err):
            raise
        raise ModelError(f"{path}: {err}") from err
    except (TypeError, ValueError, KeyError, IndexError, AttributeError) as err:  # a part the schema leaves open
        raise ModelError(f"{path}: malformed model file ({type(err).__name__}: {err})") from err


# --------------------------------------------------------------------------------------------
# Learning


def _labelled(tracks: list[Track]) -> list[Track]:
    lab = [t for t in tracks if t.labels is not None and (t.labels >= 0).any()]
    if not lab:
        raise ModelError("none of the training logs carries ground-truth labels (/labels/subtask or "
                         "/labels/gesture); the segmenter and the constraints need labelled demonstrations")
    kinds = {t.label_kind for t in lab}
    if len(kinds) > 1:
        raise ModelError(f"training logs mix label kinds {sorted(k or '' for k in kinds)}; learn one task at a time")
    return lab


def _layout(t: Track) -> dict[str, tuple[str, ...]]:
    """Per arm, the kinematic fields a log records."""
    return {arm: k.present for arm, k in t.arms.items()}


def _check_unlabelled(lab: list[Track], extra: list[Track], method: str, seg_params: dict[str, Any]) -> None:
    """Refuse an unlabelled log the hmm segmenter fitted on ``lab`` could not decode: other
    segmentation features than the labelled logs' (their widths differ; fitting checks the
    labelled logs among themselves)."""
    if not extra:
        return
    seg = make_segmenter(method, **seg_params)  # unfitted: its feature settings only
    if not isinstance(seg, HSMMSegmenter):  # paper reads each log on its own
        return
    args = seg.feature_settings()
    want = frame_features(lab[0], *args)[1].shape[1]
    for t in extra:
        got = frame_features(t, *args)[1].shape[1]
        if got == want:
            continue
        a, b = _layout(t), _layout(lab[0])
        diff = "; ".join(f"{arm}: {', '.join(a.get(arm, ())) or 'nothing'} where {Path(lab[0].path).name} records "
                         f"{', '.join(b.get(arm, ())) or 'nothing'}" for arm in sorted(set(a) | set(b)) if a.get(arm) != b.get(arm))
        raise ModelError(f"{t.path}: an unlabelled log gives {got} segmentation features where the labelled logs give "
                         f"{want} ({diff or 'other joint counts'}); learn labels unlabelled logs with the segmenter "
                         "fitted on the labelled ones, so they must record the signals it reads")


def calibrate(tracks: list[Track], labels: list[np.ndarray], *, method: str, seg_params: dict[str, Any],
              parameters: Sequence[str], margins: Sequence[float], persistence_ms: float,
              tolerance_ms: float | None = None, safety: float = 1.5, cap_frac: float = 0.5,
              on_progress: Callable[[str], None] | None = None,
              constraint_labels: list[np.ndarray] | None = None, workers: int | None = None) -> Calibration:
    """Leave-one-demonstration-out false-alarm rates per margin (see the module docstring).

    Also calibrates one margin per monitored ``arm.parameter``: the smallest margin of the grid
    at which that parameter raised no alarm on any held-out log (either decoding). ``--margin auto``
    applies these; a uniform ``--margin K`` applies K to every parameter.

    ``tolerance_ms`` None calibrates the boundary tolerance per decoding from the held-out logs'
    boundary errors (nearest predicted boundary to each true one): their median (offline) or 90th
    percentile (causal, which lags) + 50 ms, within [100, 1500] ms.

    ``constraint_labels`` (logs with executional-error labels): the constraints are fitted on
    these (error-free clips only) and a held-out violation counts as a false alarm only when it
    starts inside a clip labelled error-free.

    ``workers``: segmenters fitted at a time, on threads (None: one per CPU; the same model as one
    at a time, :mod:`ctxlog.analysis.threads`). ``on_progress`` gets a message per segmenter
    fitted and per held-out log scored.
    """
    n = len(tracks)
    safe = constraint_labels if constraint_labels is not None else labels
    margins = sorted(float(m) for m in margins)
    if n < 2:
        return Calibration(margins, None, 1.0, tolerance_ms=dict.fromkeys(DECODINGS, float(
            DEFAULT_TOLERANCE_MS if tolerance_ms is None else tolerance_ms)),
            note="a single demonstration: no leave-one-out calibration, default 1 sd")
    alarms = {p: np.zeros((n, len(margins)), bool) for p in ("offline", "causal")}
    par_alarm: dict[tuple[str, str], np.ndarray] = {}
    overlaps = []
    folds: list[tuple[Track, SubtaskConstraints, list[int], dict[str, np.ndarray]]] = []
    errs: dict[str, list[float]] = {"offline": [], "causal": []}
    signed: dict[str, list[dict[str, list[float]]]] = {"offline": [], "causal": []}
    subjects = [t.subject for t in tracks]
    by_subject = len(set(subjects)) >= 3
    # the monitor's segmenter (grasper gated by default) and, for comparison, the same
    # method on every signal: both scored on each held-out log
    seg_rows: dict[str, list[dict[str, float]]] = {"monitor": [], "all_signals": []}
    all_signals = ({**seg_params, "exclude": [], "grasper_gate": False}
                   if method == "hmm" and (seg_params.get("exclude") or seg_params.get("grasper_gate")) else None)
    # leave the demonstration out, and with >= 3 subjects its subject's other demonstrations
    # too, so the margins are measured on a subject the model has not seen
    keeps = [tuple(j for j in range(n) if j != i and not (by_subject and subjects[j] == subjects[i]))
             for i in range(n)]
    # a subject's logs share one training set: its segmenters are fitted once, all of them side by side
    sets = list(dict.fromkeys(keeps))
    specs = [(k, p) for k in sets for p in ([seg_params] if all_signals is None else [seg_params, all_signals])]

    def fit(spec: tuple[tuple[int, ...], dict[str, Any]]) -> Segmenter:
        keep, params = spec
        return make_segmenter(method, **params).fit([tracks[j] for j in keep], [labels[j] for j in keep])

    def done(k: int, total: int) -> None:
        if on_progress:
            on_progress(f"segmenter {k}/{total} fitted")

    got = iter(map_threads(fit, specs, workers, on_done=done))  # in the order of specs
    fitted = {k: (next(got), None if all_signals is None else next(got)) for k in sets}
    for i in range(n):
        keep = list(keeps[i])
        tr = [tracks[j] for j in keep]
        ys = [labels[j] for j in keep]
        seg, alls = fitted[keeps[i]]
        cons = SubtaskConstraints(parameters=tuple(parameters)).fit(tr, [safe[j] for j in keep])
        held = tracks[i]
        seq = reference_transitions(ys)["sequence"]
        preds = {"offline": seg.predict(held)}
        preds["causal"] = seg.predict_causal(held) if seg.causal_supported else preds["offline"]
        overlaps.append(segment_overlap(preds["offline"], labels[i]))
        seg_rows["monitor"].append(_segmentation_row(held, preds, labels[i]))
        if alls is not None:
            seg_rows["all_signals"].append(_segmentation_row(held, dict(zip(("offline", "causal"), alls.predict_both(held),
                                                                           strict=True)), labels[i]))
        for key in cons.keys:
            for p in ("offline", "causal"):
                par_alarm.setdefault((p, key), np.zeros((n, len(margins)), bool))
        folds.append((held, cons, seq, preds))
        for p in ("offline", "causal"):
            errs[p] += transition_errors_s(preds[p], labels[i], held.t_ns)
            signed[p].append(signed_transition_errors_s(preds[p], labels[i], held.t_ns))
        if on_progress:
            on_progress(f"{Path(held.path).name} scored")
    if tolerance_ms is None:
        q = {"offline": 50, "causal": 90}  # the causal decoding lags: its boundary error has a long tail
        tol = {p: float(np.clip(np.percentile(e, q[p]) * 1e3 + 50, 100, 1500)) if e else DEFAULT_TOLERANCE_MS
               for p, e in errs.items()}
    else:
        tol = {"offline": float(tolerance_ms), "causal": float(tolerance_ms)}
    durations = median_durations_s(labels, [t.t_ns for t in tracks])
    d_min = median_durations_s(labels, [t.t_ns for t in tracks], "min")
    d_max = median_durations_s(labels, [t.t_ns for t in tracks], "max")
    fixed = tolerance_ms is not None
    windows = {p: {} if fixed else transition_windows(signed[p], durations, default_ms=tol[p], cap_frac=cap_frac,
                                                         sequence=reference_transitions(labels)["sequence"],
                                                         max_durations_s=d_max)
               for p in ("offline", "causal")}
    for i, (held, cons, seq, preds) in enumerate(folds):
        # nested: the held-out log's windows come from the other subjects' boundary errors only,
        # so the false-alarm rates below are not fitted to the log they are measured on
        others = keeps[i]
        for p, ids in preds.items():
            w_i = {} if fixed else transition_windows([signed[p][j] for j in others], durations,
                                                      default_ms=tol[p], cap_frac=cap_frac, sequence=seq,
                                                      max_durations_s=d_max)
            for k, m in enumerate(margins):
                vs = detect_violations(held, ids, cons, m, persistence_ms=persistence_ms,
                                       tolerance_ms=tol[p], first=seq[0], last=seq[-1], decoding=p, windows=w_i,
                                       sequence=seq, min_duration_s=d_min)
                if constraint_labels is not None:  # only violations in known error-free clips are false
                    known = safe[i] != UNLABELLED
                    vs = [v for v in vs if known[min(int(np.searchsorted(held.t_ns, v.start_ns)), len(held) - 1)]]
                alarms[p][i, k] = bool(vs)
                for v in vs:
                    par_alarm[(p, f"{v.arm}.{v.parameter}")][i, k] = True
    rate = {p: a.mean(axis=0).tolist() for p, a in alarms.items()}
    rate["any"] = (alarms["offline"] | alarms["causal"]).mean(axis=0).tolist()
    ok = [m for m, r in zip(margins, rate["any"], strict=True) if r == 0]
    uniform = ok[0] if ok else margins[-1]
    per: dict[str, dict[str, float]] = {"offline": {}, "causal": {}}
    per_rate: dict[str, dict[str, list[float]]] = {"offline": {}, "causal": {}}
    for (p, key), a in sorted(par_alarm.items()):
        r = a.mean(axis=0)
        per_rate[p][key] = r.tolist()
        free = [m for m, x in zip(margins, r, strict=True) if x == 0]
        # Where no margin of the grid is alarm-free, widening stops helping at the first margin
        # with the lowest rate: the remaining alarms come from context (boundary) errors, which a
        # wider envelope would only trade for missed faults.
        k_free = float(free[0] if free else margins[int(np.argmin(r))])
        per[p][key] = float(round(safety * k_free + (0.5 if safety > 1 else 0.0), 3))
    stuck = sorted({f"{k} ({p})" for p, d in per_rate.items() for k, r in d.items() if r[-1] > 0})
    note = ("each demonstration held out" + (" with its subject" if by_subject else "")
            + f"; auto = per-parameter margins, {safety:g} x the smallest alarm-free margin + 0.5")
    if stuck:
        note += f"; still alarming at the largest margin: {', '.join(stuck)}"
    return Calibration(
        margins=margins, false_alarm_rate=rate, default_margin_sd=float(uniform),
        uniform_margin_free_of_alarms=bool(ok), per_parameter=per, per_parameter_false_alarm_rate=per_rate,
        safety=safety, tolerance_ms=tol,
        boundary_rule="edge envelopes, per-transition windows" if not fixed else "edge envelopes, fixed window",
        transition_windows=windows,
        subtask_duration_s={int(k): {"median": v, "min": d_min[k], "max": d_max[k]} for k, v in durations.items()},
        window_cap_frac=cap_frac, folds="leave-one-subject-out" if by_subject else "leave-one-demonstration-out",
        held_out_logs=[Path(t.path).name for t in tracks], loo_overlap=float(np.nanmean(overlaps)), note=note,
        segmentation={k: {"per_log": [_finite_or_none(r) for r in v], **_finite_or_none(_mean_rows(v))}
                      for k, v in seg_rows.items() if v})


def _segmentation_row(held: Track, preds: dict[str, np.ndarray], gt: np.ndarray) -> dict[str, Any]:
    """Segmentation figures of one held-out log (labelled samples only; jitter in s)."""
    row: dict[str, Any] = {"log": Path(held.path).name}
    for p, ids in preds.items():
        sfx = "" if p == "offline" else "_causal"
        errs = [x for v in signed_transition_errors_s(ids, gt, held.t_ns).values() for x in v]
        row[f"overlap{sfx}"] = segment_overlap(ids, gt)
        row[f"accuracy{sfx}"] = frame_accuracy(ids, gt)
        row[f"iou{sfx}"] = mean_iou(ids, gt)
        row[f"max_abs_jitter_s{sfx}"] = float(max(map(abs, errs))) if errs else float("nan")
    return row


def _finite_or_none(d: dict[str, Any]) -> dict[str, Any]:
    """NaN (no labelled segment, no matched transition) as null: the model file is strict JSON."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def _mean_rows(rows: list[dict[str, Any]]) -> dict[str, float]:
    keys = [k for k in rows[0] if k != "log"]
    return {k: float(np.nanmean([r[k] for r in rows])) if any(np.isfinite(r[k]) for r in rows) else float("nan")
            for k in keys}


def transition_windows(errors: Sequence[dict[str, list[float]]], durations_s: dict[int, float], *,
                       default_ms: float, pad_ms: float = 50.0, cap_frac: float = 0.5, z: float = 3.0,
                       sequence: Sequence[int] | None = None, max_durations_s: dict[int, float] | None = None
                       ) -> dict[str, dict[str, Any]]:
    """Per transition ``"a->b"``, how far the segmenter's boundary may fall from the truth, from
    its signed errors on held-out logs (``errors``: one :func:`signed_transition_errors_s` map
    per log): ``late_ms`` (predicted after the truth) = max(largest delay seen, mean + z sd) +
    ``pad_ms``, ``early_ms`` likewise for advances; each at most ``cap_frac`` x the median
    duration of the subtask the window lies in (``a`` for late, ``b`` for early), so a short
    subtask is never swallowed by its neighbour. Transitions never matched use ``default_ms``.

    A transition that jumps over subtasks of the task's ``sequence`` (``4 -> 6`` over
    "Dropping") lists them in ``skipped`` and widens both windows by their median durations: the
    segmenter missed them, so their whole envelopes apply there (see ``context_bounds``)."""
    pooled: dict[str, list[float]] = {}
    for e in errors:
        for k, v in e.items():
            pooled.setdefault(k, []).extend(v)
    out: dict[str, dict[str, Any]] = {}
    keys = set(pooled) | {f"{a}->{b}" for a in durations_s for b in durations_s if a != b}
    seq = [int(x) for x in (sequence or [])]
    for key in sorted(keys):
        a, b = (int(x) for x in key.split("->"))
        err_s = np.asarray(pooled.get(key, []), float)
        if len(err_s):
            mu, sd = float(err_s.mean()), float(err_s.std(ddof=1)) if len(err_s) > 1 else 0.0
            late = max(err_s.max(), mu + z * sd, 0.0) * 1e3 + pad_ms
            early = max(-err_s.min(), -(mu - z * sd), 0.0) * 1e3 + pad_ms
        else:
            late = early = default_ms
        skipped = seq[seq.index(a) + 1:seq.index(b)] if a in seq and b in seq and seq.index(b) > seq.index(a) + 1 \
            else []
        extra = 1e3 * sum((max_durations_s or durations_s).get(c, 0.0) for c in skipped)
        cap_a = cap_frac * durations_s.get(a, np.inf) * 1e3
        cap_b = cap_frac * durations_s.get(b, np.inf) * 1e3
        out[key] = {"late_ms": round(float(min(late + extra, cap_a + extra)), 1),
                    "early_ms": round(float(min(early + extra, cap_b + extra)), 1), "n": len(v)}
        if skipped:
            out[key]["skipped"] = skipped
    return out


def learn(paths: Sequence[str | os.PathLike[str]], *, method: str = DEFAULT_METHOD,
          margins: Sequence[float] = DEFAULT_MARGINS, persistence_ms: float = DEFAULT_PERSISTENCE_MS,
          tolerance_ms: float | None = None,
          parameters: Sequence[str] = DEFAULT_PARAMETERS, vision: bool = True,
          segmenter_params: dict[str, Any] | None = None,
          on_progress: Callable[[str], None] | None = None, workers: int | None = None) -> ContextModel:
    """Learn a context model from fault-free canonical logs (with ground-truth labels).

    Args:
        paths: canonical MCAP logs of fault-free demonstrations of one task.
        method: segmentation method (``hmm`` default, ``paper``).
        margins: margin grid (sd) measured by the leave-one-out calibration.
        persistence_ms: minimum violation duration.
        tolerance_ms: boundary tolerance (see :mod:`ctxlog.analysis.violations`); None calibrates
            it per decoding from the held-out boundary errors.
        parameters: monitored parameters (see :data:`ctxlog.analysis.constraints.PARAMETERS`).
        vision: learn the block reference track from the logs' videos.
        segmenter_params: parameters of the segmenter; for ``hmm`` the defaults are
            :data:`ctxlog.analysis.segment.MONITOR_PARAMS`: every signal with the grasper gated
            by the context decoded without it, the relative features, boosted emissions at
            exponent 1 (``{"exclude": ["grasper"]}``: the grasper and the jaw joints left out, no
            gate; ``{"grasper_gate": False}``: the grasper read everywhere;
            ``{"emission": "gaussian"}``: the LDA-Gaussian emissions at the segmenter's own weight).
        on_progress: called with a short message per segmenter fitted and per held-out log scored.
        workers: the calibration's segmenters fitted at a time, on threads (None: one per CPU),
            beside the segmenter on every log (one thread more); the model is the same with any
            number (:mod:`ctxlog.analysis.threads`). ``on_progress`` is called in the calling thread.
    """
    if not paths:
        raise ModelError("learn needs at least one training log")
    seg_params = dict(segmenter_params or {})
    if method == "hmm":
        # the monitor's segmenter reads the grasper through the gate only: a grasper fault must not
        # re-segment the log around itself (opening the jaws mid-carry would otherwise be decoded
        # as "dropping"), so where the jaws are implausible for the grasper-free context the frame
        # is judged without them (docs/analysis.md, grasper gate). The relative features and the
        # boosted emissions: the context on surgeons left out is better in overlap (docs/results.md);
        # the boosted scaled likelihood is used as it is (exponent 1)
        for key in ("exclude", "grasper_gate", "relative", "emission"):
            seg_params.setdefault(key, MONITOR_PARAMS[key])
        if "grasper" in seg_params["exclude"]:
            seg_params["grasper_gate"] = False  # nothing to gate
        if seg_params["emission"] == "boosted":
            seg_params.setdefault("emission_weight", MONITOR_PARAMS["emission_weight"])
    tracks = [load_track(Path(p)) for p in paths]
    if "exclude" in seg_params:
        seg_params["exclude"] = with_jaw_joints(seg_params["exclude"], tracks)
    lab = _labelled(tracks)
    # unlabelled logs are segmented by the fitted segmenter for the constraints: refuse one it
    # could not decode now, not after the calibration's fits
    extra = [t for t in tracks if all(t is not u for u in lab)]
    _check_unlabelled(lab, extra, method, seg_params)
    labels = labels_of(lab)
    choice = None
    if seg_params.get("normalize") == "auto":
        choice = _choose_normalize(lab, method, seg_params, workers)
        seg_params["normalize"] = choice["chosen"]
    has_errors = any(t.errors is not None for t in lab)
    # with executional-error labels the constraints are what error-free clips do: erroneous
    # clips and frames outside every labelled clip (unlabelled, not known to be safe) are left out
    safe = [safe_labels(y, t.errors) for t, y in zip(lab, labels, strict=True)]

    # the segmenter on every log is fitted on a thread of its own, beside the calibration's fits
    seg, cal = run_beside(
        lambda: make_segmenter(method, **seg_params).fit(lab, labels),
        lambda: calibrate(lab, labels, method=method, seg_params=seg_params, parameters=parameters, margins=margins,
                          persistence_ms=persistence_ms, tolerance_ms=tolerance_ms, on_progress=on_progress,
                          constraint_labels=safe if has_errors else None, workers=workers),
        workers)
    if on_progress:
        on_progress("segmenter on every log fitted")
    # logs without labels are labelled by the fitted segmenter for the constraints
    all_tr = lab + extra
    all_y = labels + [seg.predict(t) for t in extra]
    cons = SubtaskConstraints(parameters=tuple(parameters)).fit(all_tr, safe + all_y[len(lab):])
    ref = reference_transitions(labels)
    names: dict[int, str] = {}
    for t in lab:
        names.update(t.label_names)
    subtasks = {int(s): names.get(int(s), str(s)) for s in cons.subtasks_}
    cal.segmenter_choice = choice
    cal.label_copies = [{"a": Path(c.a).name, "b": Path(c.b).name, "shared": round(c.shared, 3),
                         "boundaries": list(c.boundaries), "message": c.message()}
                        for c in shared_boundaries(lab)] or None
    det = None
    if has_errors:
        det = ExecutionalErrorDetector().fit(lab, labels, [t.errors for t in lab])
        cal.error_labels = _error_clip_counts(lab)
    vis = learn_vision(lab) if vision else None
    inputs = [{"path": str(Path(p)), "sha256": sha256_file(Path(p)), "bytes": Path(p).stat().st_size} for p in paths]
    params = {"method": method, "segmenter_params": seg.get_params(), "margins": [float(m) for m in margins],
              "persistence_ms": float(persistence_ms),
              "tolerance_ms": None if tolerance_ms is None else float(tolerance_ms), "parameters": list(parameters), "vision": bool(vision)}
    prov = {"inputs": inputs, "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "subjects": sorted({t.subject for t in lab})}
    return ContextModel(params, lab[0].label_kind or "subtask", subtasks, ref, seg, cons, cal, vis, prov, det)


def _choose_normalize(lab: list[Track], method: str, seg_params: dict[str, Any],
                      workers: int | None = None) -> dict[str, Any]:
    """``normalize="auto"``: the hmm's feature normalization (``none``, ``log`` or ``both``) with
    the best mean causal overlap when each training subject is held out in turn (the inner folds
    of ``python -m ctxlog.analysis.loso --nested normalize=none,log,both``, so a model learned this
    way scores on new subjects what that command prints)."""
    # imported here, not at the top: `python -m ctxlog.analysis.loso` runs that module as __main__
    from .loso import choose_normalize

    if method != "hmm":
        raise ModelError(f"normalize='auto' is an option of the hmm segmenter, not of {method!r}")
    subjects = sorted({t.subject for t in lab})
    if len(subjects) < 2:
        raise ModelError(f"--segment-normalize auto chooses by leaving each subject out and needs labelled logs of "
                         f"at least 2 subjects; got {len(subjects)} ({', '.join(subjects)}): pass none, log, both or ensemble")
    chosen, got = choose_normalize(lab, seg_params, method, workers)
    return {"parameter": "normalize", "values": list(got),
            "causal_overlap": [x if np.isfinite(x) else None for x in got.values()],
            "chosen": chosen, "folds": f"leave one subject out over {len(subjects)} training subjects"}


def _error_clip_counts(tracks: list[Track]) -> dict[str, Any]:
    """Labelled gesture clips used for the constraints (error-free) and left out (erroneous),
    counted from the logs' ``/labels/error_clips`` events, and ``logs_without_error_labels``: the
    names of the labelled logs that have none, whose every clip the constraints and the error
    envelope take as error-free, as they take any demonstration (the error detector's forests
    learn from the logs with labels only)."""
    out: dict[str, Any] = {"error_free_clips": 0, "erroneous_clips_left_out": 0, "logs_with_error_labels": 0,
                           "logs_without_error_labels": []}
    for t in tracks:
        if t.errors is None:
            out["logs_without_error_labels"].append(Path(t.path).name)
            continue
        out["logs_with_error_labels"] += 1
        with LogReader(t.path) as r:
            evs = r.events(Topic.LABEL_ERROR_CLIPS) if r.has(Topic.LABEL_ERROR_CLIPS) else []
        for e in evs:
            out["erroneous_clips_left_out" if e.metadata.get("error") == "1" else "error_free_clips"] += 1
    return out


def learn_vision(tracks: list[Track], rate_hz: float = 10.0) -> dict[str, Any] | None:
    """Reference block track (medoid of the demonstrations) and the fault-free DTW threshold."""
    from .vision import analyse_video, medoid_reference, resample_track, ssim_peak

    with_cam = [t for t in tracks if t.cameras]
    if not with_cam:
        return None
    cam = with_cam[0].cameras[0]
    series, used, peaks = [], [], []
    for t in with_cam:
        if cam not in t.cameras:
            continue
        va = analyse_video(t.path, cam)
        peaks.append(ssim_peak(va))
        if len(va.t_ns) < 2 or va.block[:, 2].mean() < 0.05:
            continue
        series.append(resample_track(va, rate_hz))
        used.append(Path(t.path).name)
    if not series:
        return {"camera": cam, "reference_track": None, "note": "no red block found in the training videos"}
    ref, thr = medoid_reference(series)
    z_max = max(p[0] for p in peaks)
    d_max = max(p[1] for p in peaks)
    return {"camera": cam, "rate_hz": rate_hz, "reference_track": np.round(ref, 5).tolist(),
            "dtw_threshold": float(thr), "dtw_factor": 1.5,
            "ssim_z": float(1.1 * z_max), "ssim_min_drop": float(1.1 * d_max),
            "ssim_fault_free_max": {"z": z_max, "dissimilarity": d_max}, "logs": used}


__all__ = ["DEFAULT_MARGINS", "Calibration", "ContextModel", "calibrate", "learn", "learn_vision", "load_model",
           "transition_windows"]
