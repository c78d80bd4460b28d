"""The live safety monitor: the causal decoding of ``annotate`` one kinematics sample at a time.

:class:`Monitor` keeps the state of every causal step of ``ctxlog annotate`` (the frame
features, the forward filter over the subtask model, the per-subtask envelopes with their
boundary windows, the persistence of out-of-bounds runs, the failure-risk rules) and returns,
for each sample or block of samples, the alerts that became true with it:

- ``subtask``: the causal segmentation entered a subtask (at its first sample);
- ``violation_start`` / ``violation_end``: a violation of ``/ctxlog/violations`` (decoding causal)
  became known (its persistence elapsed) or ended (the signal came back inside, or
  :meth:`Monitor.finish`); one that goes on over a subtask change stays one violation, naming
  every subtask it went through;
- ``predicted_failure``: the risk model's alarm of ``/ctxlog/risk_alarms``.

The alerts carry exactly what ``annotate_log`` writes for the causal decoding of the same samples
(the same ``Violation`` values, the same subtask runs, the same alarm); tests/live compares them
on every sample log. The sample rate is the median interval of the first
:data:`RATE_SAMPLES` samples (``annotate`` takes the whole log's median: for a recorder at a
steady rate they agree), unless ``rate_hz`` is given; samples are buffered until it is known.
Times are int64 ns, values in SI units (m, rad).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..analysis.annotate import ViolationSettings
from ..analysis.constraints import PARAMETERS, SPEED_WINDOW_S, SubtaskConstraints, parameter_values
from ..analysis.features import ARMS, Track, frame_step, runs
from ..analysis.model import ContextModel, load_model
from ..analysis.risk import FailureRisk, RiskAlarm, margin_key, record_setting
from ..analysis.segment import HSMMSegmenter
from ..analysis.violations import (
    STEP_BY_UNIT,
    Violation,
    context_bounds,
    excess_steps,
    sample_bounds,
)
from ..errors import InputError, ModelError
from ..log import Kinematics
from ..log.schemas import UNLABELLED, UNLABELLED_NAME, readable_label

AHEAD = 1000  # samples ahead whose envelopes are computed with a block's (see Monitor._bounds)
RATE_SAMPLES = 11  # samples whose median interval gives the rate when rate_hz is not given
_POINTWISE = {"x", "y", "z", "grasper", *(f"j{i}" for i in range(8))}  # a sample's own value
_RATES = {"vx", "vy", "vz", "speed", "grasper_rate"}  # backward rates over SPEED_WINDOW_S
_STEP_DEFAULT = 1e-4
ALERT_KINDS = ("subtask", "violation_start", "violation_end", "predicted_failure")


@dataclass
class Alert:
    """Something the monitor learned from the samples just given.

    Attributes:
        kind: one of :data:`ALERT_KINDS`.
        t_ns: when it happened in the recording (ns): the subtask's first sample, the
            violation's first (``violation_start``) or last (``violation_end``) violating
            sample, the risk alarm's time.
        detected_ns: time of the sample that made it known (ns, >= ``t_ns``).
        message: one line for a human.
        subtask, subtask_name: the subtask in force (``subtask``) or violated.
        violation: the violation (for ``violation_start`` as known so far: its ``end_ns`` is
            the detection time; ``violation_end`` carries the final one).
        alarm: the risk alarm (``predicted_failure``).
    """

    kind: str
    t_ns: int
    detected_ns: int
    message: str
    subtask: int | None = None
    subtask_name: str = ""
    violation: Violation | None = None
    alarm: RiskAlarm | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able view (``ctxlog monitor --json`` prints one per line)."""
        d: dict[str, Any] = {"kind": self.kind, "t_ns": self.t_ns, "detected_ns": self.detected_ns,
                             "message": self.message, "subtask": self.subtask, "subtask_name": self.subtask_name}
        if self.violation is not None:
            d["violation"] = self.violation.to_dict()
        if self.alarm is not None:
            d["alarm"] = self.alarm.to_dict()
        return d


@dataclass
class _Run:
    """An out-of-bounds run of one (arm, parameter, bound) that is still open."""

    start_ns: int
    lasting: bool = False
    pend: list[np.ndarray] | None = None  # t, ids, v, lim, exc of the run while not lasting
    cur: Violation | None = None  # the open violation (lasting runs)
    rm: float = -np.inf  # running maximum excess of the open violation
    last_id: int = UNLABELLED  # subtask of the run's last sample so far


class Monitor:
    """Causal subtask recognition and context-specific violation detection, live.

    Args:
        model: a :class:`~ctxlog.analysis.model.ContextModel` (or its JSON file) from ``ctxlog learn``
            with a causal segmenter (method ``hmm``) and the edge-envelope boundary rule.
        margin: margin in sd, or None / "auto" for the model's calibrated causal margins (as
            ``ctxlog annotate --margin``).
        risk: a failure-risk model (:class:`~ctxlog.analysis.risk.FailureRisk` or its JSON
            file) fitted on causal violations of this model at this margin.
        persistence_ms: minimum violation duration (default: the model's).
        rate_hz: the kinematics rate (Hz); None estimates it from the first samples.

    Feed it with :meth:`update` and call :meth:`finish` at the end of the recording.
    """

    def __init__(self, model: ContextModel | str | os.PathLike[str], margin: float | str | None = None,
                 risk: FailureRisk | str | os.PathLike[str] | None = None, *, persistence_ms: float | None = None,
                 rate_hz: float | None = None) -> None:
        self.model = model if isinstance(model, ContextModel) else load_model(model)
        seg = self.model.segmenter
        if not isinstance(seg, HSMMSegmenter) or not seg.causal_supported:
            raise ModelError(f"the live monitor needs a causal segmenter (method 'hmm'); this model's "
                             f"method {seg.name!r} decodes whole logs only")
        self.seg = seg
        self.cfg = ViolationSettings.of(self.model, margin, persistence_ms)
        if not self.cfg.edges:
            raise ModelError("this model file predates the causal boundary rule (its calibration has no "
                             "'boundary_rule'): its boundary tolerance looks at later samples; relearn it "
                             "with ctxlog learn")
        self.kw = self.cfg.kwargs("causal")
        self.margin_sd = self.kw["margin_sd"]
        self.risk: FailureRisk | None = None
        if risk is not None:
            self.risk = risk if isinstance(risk, FailureRisk) else FailureRisk.load(risk)
            self.risk.check_context(self.model.identities, margin_key(margin),
                                    where=str(risk) if not isinstance(risk, FailureRisk) else "risk model")
            if self.risk.decoding != "causal":
                raise ModelError(f"risk model reads the {self.risk.decoding or 'offline and causal'} violations; a live "
                                 "monitor has the causal ones only (fit it with decoding='causal')")
        cons = self.model.constraints
        self.names = {UNLABELLED: UNLABELLED_NAME, **{i: readable_label(n, i) for i, n in self.model.subtasks.items()}}
        # envelope tables: row j of each entry = bounds of subtask keys[j] (NaN: no statistics)
        self._keys = np.unique(np.r_[np.asarray(seg.states_, np.int64),
                                     np.asarray(cons.subtasks_, np.int64)])
        self._base = sample_bounds(cons, self.margin_sd, self._keys)
        self._LO = np.stack([lo for _, lo, _ in self._base])  # [entry, subtask key]
        self._HI = np.stack([hi for _, _, hi in self._base])
        self._col = {int(k): j for j, k in enumerate(self._keys)}
        # per subtask column, each entry's own bounds as floats (the one-sample fast path; NaN fails <=)
        self._LOl = [self._LO[:, j].tolist() for j in range(len(self._keys))]
        self._HIl = [self._HI[:, j].tolist() for j in range(len(self._keys))]
        self._nan = np.full((len(self._base), 1), np.nan)
        self._none = np.full(1, np.nan)
        self._cons = _Memo(cons)
        self._ahead: tuple[Any, ...] | None = None
        for b, _, _ in self._base:
            p = b["parameter"]
            if p not in _POINTWISE and p not in _RATES:
                raise ModelError(f"monitored parameter {p!r} is not one the live monitor knows to be causal "
                                 f"(known: {sorted(_POINTWISE | _RATES)})")
        self._rates = any(b["parameter"] in _RATES for b, _, _ in self._base)
        self._rate_given = rate_hz
        self._pending: list[dict[str, Kinematics]] = []
        self._n_pending = 0
        self._started = False
        self.n = 0  # samples processed
        self.t_last: int | None = None  # last sample given
        self._hist: dict[str, Kinematics] = {}  # the last samples, for the rate parameters
        self.subtask: int | None = None  # subtask in force
        self._run_start_ns = 0
        self._prev_last: tuple[int, int] | None = None  # (time, id) of the sample before the run
        self._first: tuple[int, int] | None = None  # (time, id) of the log's first sample
        self._last_t: int  # time (ns) of the last sample pushed; set by the first push, read after it
        self._open: dict[tuple[int, str], _Run] = {}
        self.violations: list[Violation] = []  # finished causal violations, in order of end
        self._pool: list[Violation] = []  # what the risk model reads (record-setting + open)
        self.alarm: RiskAlarm | None = None
        self.finished = False
        self.spans: list[list[int]] = []  # [start_ns, end_ns (last sample), subtask id] of the causal runs

    # -- public --------------------------------------------------------------------------

    @property
    def rate_hz(self) -> float | None:
        """The kinematics rate in use (Hz), once known."""
        return getattr(self, "_rate", None)

    @property
    def t_first(self) -> int | None:
        """Time of the recording's first sample (ns), once processed."""
        return None if self._first is None else self._first[0]

    def update(self, arms: Mapping[str, Kinematics]) -> list[Alert]:
        """Process the next sample(s): ``arms`` maps ``"left"`` / ``"right"`` to Kinematics rows
        sharing one ``t_ns`` (int64 ns, increasing). Returns the alerts that became true."""
        if self.finished:
            raise InputError("Monitor.update after finish(): start a new Monitor for a new recording")
        arms = {a: arms[a] for a in ARMS if a in arms}
        if not arms:
            raise InputError(f"Monitor.update: no arm among {ARMS} in {sorted(arms)}")
        t = next(iter(arms.values())).t_ns
        for a, k in arms.items():
            if len(k) != len(t) or (k.t_ns is not t and not np.array_equal(k.t_ns, t)):
                raise InputError(f"Monitor.update: arm {a!r} has other sample times than {next(iter(arms))!r} "
                                 f"(first {int(k.t_ns[0]) if len(k) else None} ns): align the arms on one clock")
        if len(t) == 0:
            return []
        prev = self.t_last if self.t_last is not None else np.iinfo(np.int64).min
        if int(t[0]) <= prev or (len(t) > 1 and np.any(np.diff(t) <= 0)):
            bad = int(t[0]) if int(t[0]) <= prev else int(t[1:][np.diff(t) <= 0][0])
            raise InputError(f"Monitor.update: sample at {bad} ns is not after the previous one "
                             f"({prev if int(t[0]) <= prev else 'in the same block'} ns): samples must come in time order")
        self.t_last = int(t[-1])
        if self._started:
            return self._process(arms)
        self._pending.append(arms)
        self._n_pending += len(t)
        if self._n_pending < RATE_SAMPLES and self._rate_given is None:
            return []
        return self._start()

    def finish(self) -> list[Alert]:
        """End of the recording: the open violations end at the last sample; the alarm, if any,
        is final. Returns the alerts of the samples still buffered and of the ends."""
        if self.finished:
            return []
        out = self._start(final=True) if not self._started and self._pending else []
        self.finished = True
        t_end = self.t_last if self.t_last is not None else 0
        if self.spans:
            self.spans[-1][1] = t_end
        for key in list(self._open):
            run = self._open.pop(key)
            if run.lasting and run.cur is not None:
                out.append(self._end(run.cur, t_end))
        out += self._check_risk(t_end)
        return out

    # -- start-up ------------------------------------------------------------------------

    def _start(self, final: bool = False) -> list[Alert]:
        blocks = self._pending
        arms = {a: Kinematics.concatenate([b[a] for b in blocks]) for a in blocks[0]}
        t = next(iter(arms.values())).t_ns
        if self._rate_given is not None:
            rate = float(self._rate_given)
            dt = round(1e9 / rate)
        else:
            d = np.median(np.diff(t)) if len(t) > 1 else 0.0
            rate = 1e9 / float(d) if d > 0 else 0.0
            dt = int(d)
        self._rate, self._dt = rate, dt
        self._w_rate = 0
        if self._rates and len(t) > 1:
            dts = float(np.median(np.diff(t))) / 1e9

            self._w_rate = max(1, round(SPEED_WINDOW_S / dts)) if dts > 0 else 1
        if self._rates and self._n_pending <= self._w_rate and not final:
            return []  # the first samples' rates need sample w (annotate repeats it backwards)
        self._step = frame_step(rate, self.seg.frame_rate_hz)
        self._dec = self.seg.causal_decoder(rate)  # features, normalization, grasper gate, forward filter
        self._started = True
        self._pending = []
        return self._process(arms)

    # -- one block -----------------------------------------------------------------------

    def _process(self, arms: dict[str, Kinematics]) -> list[Alert]:
        out: list[Alert] = []
        t = next(iter(arms.values())).t_ns
        b = len(t)
        g = np.arange(self.n, self.n + b)
        # subtask of each sample: the last decoded frame's (frames are every step-th sample)
        fsel = np.flatnonzero(g % self._step == 0)
        if len(fsel):
            fid = self.seg.states_[self._dec.push(t[fsel], arms, fsel)]
            j = np.searchsorted(fsel, np.arange(b), side="right") - 1
            ids = np.where(j >= 0, fid[np.maximum(j, 0)], -1 if self.subtask is None else self.subtask)
        else:
            ids = np.full(b, self.subtask, np.int64)
        ids = ids.astype(np.int64)
        if self._first is None:
            self._first = (int(t[0]), int(ids[0]))
        # what defines the current run for context_bounds (see _bounds): taken before the changes
        pre = (self.n, self._prev_last, self._run_start_ns, self.subtask)
        head = self.subtask is None or ids[0] != self.subtask
        ch = ([0] if head else []) if b == 1 else np.flatnonzero(np.concatenate([[head], ids[1:] != ids[:-1]]))
        for i in ch:
            if i > 0:
                self._prev_last = (int(t[i - 1]), int(ids[i - 1]))
            elif self.subtask is not None:
                self._prev_last = (self._last_t, int(self.subtask))
            if self.subtask is not None or i > 0:
                self._run_start_ns = int(t[i])
            sid = int(ids[i])
            if self.spans:
                self.spans[-1][1] = int(t[i - 1]) if i > 0 else self._last_t
            self.spans.append([int(t[i]), int(t[i]), sid])
            name = self.names.get(sid, str(sid))
            out.append(Alert("subtask", int(t[i]), int(t[i]), f"entered '{name}'", sid, name))
        self.subtask = int(ids[-1])
        self._last_t = int(t[-1])
        values = self._values(arms, t)
        if b != len(self._none):
            self._none = np.full(b, np.nan)
        if self._rates:  # the last w samples: the past of the next block's rates
            ext = {a: Kinematics.concatenate([self._hist[a], k]) if a in self._hist else k for a, k in arms.items()}
            self._hist = {a: k.select(slice(max(0, len(k) - self._w_rate), None)) for a, k in ext.items()}
        self.n += b
        out += self._violations(t, ids, values, pre)
        out += self._check_risk(int(t[-1]))
        return out

    def _values(self, arms: dict[str, Kinematics], t: np.ndarray) -> list[np.ndarray | None]:
        """Per envelope entry, the parameter's values at the block's samples."""
        vals: list[np.ndarray | None] = []
        mini: Track | None = None
        shared: dict[tuple[int, str], Any] = {}
        for bd, _, _ in self._base:
            arm, p = bd["arm"], bd["parameter"]
            kin = arms.get(arm)
            if kin is None:
                vals.append(None)
            elif p in _POINTWISE:
                vals.append(PARAMETERS[p][1](kin))
            else:  # a backward rate: the last w samples before the block are its past
                if mini is None:
                    ext = {a: Kinematics.concatenate([self._hist[a], k]) if a in self._hist else k
                           for a, k in arms.items()}
                    mini = Track("live", next(iter(ext.values())).t_ns, ext)
                v = parameter_values(mini, arm, p, shared)
                vals.append(None if v is None else v[len(v) - len(t):])
        return vals

    def _bounds(self, t: np.ndarray, ids: np.ndarray, pre: tuple[Any, ...]) -> np.ndarray:
        """The envelopes ``context_bounds`` (causal) accepts at the block's samples, float[2, E, b]
        (lower, upper per envelope entry). It is given the samples that define the current run
        (the one before it, its first) ahead of the block: on the causal decoding a sample's
        envelope depends on nothing else. The envelopes of the next :data:`AHEAD` samples at
        the steady rate, should they stay in the block's last run, are computed in the same
        call and kept: the next samples usually find theirs there."""
        run = (self._run_start_ns, self.subtask)
        c = self._ahead
        if c is not None and c[0] == run:
            j = np.searchsorted(c[1], t)
            if np.all(j < len(c[1])) and np.array_equal(c[1][np.minimum(j, len(c[1]) - 1)], t):
                return c[2][:, :, j]
        n, prev_last, run_start, sub = pre
        if n == 0:
            pre_t, pre_id, first = [], [], self.kw["first"]
        elif prev_last is None:  # still in the log's first run: from its first sample
            assert self._first is not None  # set by the push that calls this, before the call
            pre_t, pre_id, first = [self._first[0]], [self._first[1]], self.kw["first"]
        else:
            pre_t, pre_id, first = [prev_last[0], run_start], [prev_last[1], sub], None
        fut = int(t[-1]) + self._dt * np.arange(1, AHEAD + 1, dtype=np.int64) if self._dt > 0 else np.zeros(0, np.int64)
        tw = np.concatenate([np.asarray(pre_t, np.int64), t, fut])
        iw = np.concatenate([np.asarray(pre_id, np.int64), ids, np.full(len(fut), ids[-1], np.int64)])
        kw = self.kw
        env = context_bounds(tw, iw, self._cons, self.margin_sd, windows=kw["windows"], default_ms=kw["tolerance_ms"],
                             first=first, last=kw["last"], sequence=kw["sequence"],
                             min_duration_s=kw["min_duration_s"], causal=True)
        E = np.stack([np.stack([lo, hi]) for _, lo, hi in env], axis=1)  # [2, E, len(tw)]
        k = len(pre_t)
        self._ahead = (run, fut, E[:, :, k + len(t):]) if len(fut) else None
        return E[:, :, k:k + len(t)]

    def _violations(self, t: np.ndarray, ids: np.ndarray, values: list[np.ndarray | None],
                    pre: tuple[Any, ...]) -> list[Alert]:
        out: list[Alert] = []
        b = len(t)
        if b == 1 and not self._open:  # one sample inside its subtask's own envelopes: nothing to do
            col = self._col.get(int(ids[0]))
            if col is not None:
                inside = True
                for v, lo_, hi_ in zip(values, self._LOl[col], self._HIl[col], strict=True):
                    if v is not None and not (lo_ <= v[0] <= hi_ or v[0] != v[0]):  # NaN values are inside
                        inside = False
                        break
                if inside:
                    return out
        if b == 1 or (ids[0] == ids[-1] and (b < 3 or np.all(ids == ids[0]))):
            col = self._col.get(int(ids[0]))
            lo = self._LO[:, col:col + 1] if col is not None else self._nan
            hi = self._HI[:, col:col + 1] if col is not None else self._nan
        else:
            pos = np.clip(np.searchsorted(self._keys, ids), 0, len(self._keys) - 1)
            known = self._keys[pos] == ids
            lo = np.where(known, self._LO[:, pos], np.nan)
            hi = np.where(known, self._HI[:, pos], np.nan)
        V = np.stack([self._none if v is None else v for v in values])  # [E, b]
        with np.errstate(invalid="ignore"):
            # context envelopes only widen the subtask's own: inside it, inside them
            need = not (~(lo > V) & ~(hi < V) & np.isfinite(lo) & np.isfinite(hi)).all()
        if not need and not self._open:
            return out
        env = self._bounds(t, ids, pre) if need else None
        for e, ((bd, _, _), v) in enumerate(zip(self._base, values, strict=True)):
            if v is None:
                continue
            for bound in ("lower", "upper"):
                key = (e, bound)
                if env is None:
                    if key not in self._open:
                        continue
                    mask = np.zeros(b, bool)
                    lim = exc = v
                else:
                    lim = env[0, e] if bound == "lower" else env[1, e]
                    with np.errstate(invalid="ignore"):
                        mask = v < lim if bound == "lower" else v > lim
                    if not mask.any() and key not in self._open:
                        continue
                    exc = (lim - v) if bound == "lower" else (v - lim)
                out += self._feed(key, bd, bound, t, ids, v, lim, exc, mask)
        return out

    # -- violation runs ------------------------------------------------------------------

    def _feed(self, key: tuple[int, str], bd: dict[str, Any], bound: str, t: np.ndarray, ids: np.ndarray,
              v: np.ndarray, lim: np.ndarray, exc: np.ndarray, mask: np.ndarray) -> list[Alert]:
        """Advance the out-of-bounds runs of one (arm, parameter, bound) over a block, as
        ``detect_violations`` finds them: a run lasting ``persistence_ms`` is one violation."""
        out: list[Alert] = []
        st, en, val = runs(mask)
        if key in self._open and not mask[0]:  # the open run ended with the previous block
            out += self._close(key, int(t[0]))
        min_ns = self.kw["persistence_ms"] * 1e6
        for a, e in zip(st[val.astype(bool)], en[val.astype(bool)], strict=True):
            run = self._open.get(key)
            if run is None:
                run = self._open[key] = _Run(int(t[a]), pend=[])
            seg = [x[a:e] for x in (t, ids, v, lim, exc)]
            if not run.lasting:
                assert run.pend is not None
                run.pend = seg if not run.pend else [np.r_[p, s] for p, s in zip(run.pend, seg, strict=True)]
                tt = run.pend[0]
                ok = np.flatnonzero((tt - run.start_ns + self._dt) >= min_ns)
                if len(ok):
                    run.lasting = True
                    pend, run.pend = run.pend, None
                    out += self._extend(run, bd, bound, pend, int(tt[ok[0]]))
            else:
                out += self._extend(run, bd, bound, seg, int(seg[0][0]))
            if e < len(mask):
                out += self._close(key, int(t[e]))
        return out

    def _extend(self, run: _Run, bd: dict[str, Any], bound: str, seg: list[np.ndarray], detected: int
                ) -> list[Alert]:
        """Samples of a lasting run: one violation from its first sample to its last, naming every
        subtask it goes through (as ``detect_violations``)."""
        tt, ii, vv, ll, xx = seg
        step = STEP_BY_UNIT.get(bd["unit"], _STEP_DEFAULT)
        red = np.minimum if bound == "lower" else np.maximum
        cur = run.cur
        seq = ii[np.concatenate([[True], ii[1:] != ii[:-1]])].tolist()
        if cur is not None and seq and seq[0] == run.last_id:
            seq = seq[1:]
        names = tuple(self._name(int(i)) for i in seq)
        run.last_id = int(ii[-1])
        if cur is None:
            s = int(ii[0])
            cur = run.cur = Violation(bd["parameter"], bd["arm"], s, names[0], bound, float(ll[0]),
                                      float(red.reduce(vv)), bd["unit"], float(bd["margin_sd"]), "causal",
                                      int(tt[0]), int(tt[-1]), excess_steps(tt, xx, step), names)
            run.rm = float(np.max(xx))
            self._pool.append(cur)
            return [Alert("violation_start", cur.start_ns, max(detected, cur.start_ns), cur.message(), s,
                          cur.subtask_name, _snapshot(cur))]
        cur.extreme = float(red(cur.extreme, red.reduce(vv)))
        cur.end_ns = int(tt[-1])
        cur.steps += excess_steps(np.r_[0, tt], np.r_[run.rm, xx], step)[1:]
        cur.subtask_names = cur.subtask_names + names
        run.rm = max(run.rm, float(np.max(xx)))
        return []

    def _name(self, sid: int) -> str:
        return readable_label(self.model.constraints.subtask_name(sid), sid)

    def _close(self, key: tuple[int, str], detected: int) -> list[Alert]:
        """The run ended (``detected``: the first sample back inside)."""
        run = self._open.pop(key)
        if run.lasting and run.cur is not None:
            return [self._end(run.cur, detected)]
        return []

    def _end(self, v: Violation, detected: int) -> Alert:
        self.violations.append(v)
        if len(self._pool) > 512:
            open_ = [r.cur for r in self._open.values() if r.cur is not None]
            self._pool = record_setting(self._pool) + [o for o in open_ if all(o is not p for p in self._pool)]
        return Alert("violation_end", v.end_ns, max(detected, v.end_ns), f"ended: {v.message()}", v.subtask,
                     v.subtask_name, v)

    def _check_risk(self, now: int) -> list[Alert]:
        if self.risk is None or self.alarm is not None or not self._pool:
            return []
        a = self.risk.alarm(self._pool)
        if a is None:
            return []
        # a run not yet lasting may still add steps before the alarm: wait until none started before it
        if not self.finished and any(not r.lasting and r.start_ns <= a.t_ns for r in self._open.values()):
            return []
        self.alarm = a
        return [Alert("predicted_failure", a.t_ns, max(now, a.t_ns), a.message(),
                      a.violations[-1].subtask if a.violations else None,
                      a.violations[-1].subtask_name if a.violations else "", alarm=a)]


class _Memo:
    """The constraints as ``context_bounds`` reads them, with the margin-dependent tables
    (:meth:`bounds`, :meth:`edge_tables`) computed once: the monitor asks for the same margin
    at every call."""

    def __init__(self, cons: SubtaskConstraints) -> None:
        self._c = cons
        self._bounds: dict[str, np.ndarray] = {}
        self._edges: dict[tuple[str, str, tuple[int, ...]], list[tuple[np.ndarray, np.ndarray]]] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._c, name)

    @property
    def subtasks_(self) -> np.ndarray:
        return self._c.subtasks_

    def rows(self, subtask_ids: np.ndarray) -> np.ndarray:
        return self._c.rows(subtask_ids)

    def entries(self, margin_sd: float | dict[str, float]) -> list[dict[str, Any]]:
        return self._c.entries(margin_sd)

    def bounds(self, margin_sd: float | dict[str, float]) -> np.ndarray:
        key = repr(margin_sd)
        if key not in self._bounds:
            self._bounds[key] = self._c.bounds(margin_sd)
        return self._bounds[key]

    def edge_tables(self, margin_sd: float | dict[str, float], side: str, keys: np.ndarray
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
        key = (repr(margin_sd), side, tuple(int(k) for k in keys))
        if key not in self._edges:
            self._edges[key] = self._c.edge_tables(margin_sd, side, keys)
        return self._edges[key]


def _snapshot(v: Violation) -> Violation:
    """A copy of ``v`` as known now (the monitor keeps extending the original)."""
    return Violation(v.parameter, v.arm, v.subtask, v.subtask_name, v.bound, v.limit, v.extreme, v.unit,
                     v.margin_sd, v.decoding, v.start_ns, v.end_ns, list(v.steps), v.subtask_names)


__all__ = ["ALERT_KINDS", "RATE_SAMPLES", "Alert", "Monitor"]
