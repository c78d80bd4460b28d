"""Executional-error detection per gesture, learned from labelled real demonstrations.

Two detectors share one error-free envelope: for each gesture, the min, max and sd of every
monitored parameter (``x``, ``y``, ``z`` in m, ``grasper`` in rad, ``speed`` in m/s, per arm) over the
samples of **error-free** clips only, and the median and maximum duration (s) of error-free clips.

``MinMaxErrorMonitor`` (the study's rule, the baseline)
    A sample is flagged when a parameter leaves the current gesture's error-free ``[min, max]``
    widened by ``margin_sd`` sd, or when the gesture has lasted longer than the longest error-free
    clip of that gesture.

``ExecutionalErrorDetector`` (default)
    A random forest on per-frame *context features*, all relative to the current gesture's
    envelope: time in the gesture over the error-free median and maximum duration, the largest
    excess so far beyond each bound (in sd), grasper travel (rad) and mean speed (m/s) so far in
    the gesture, and the gesture's error rate in the training clips. The **causal** forest sees
    the gesture so far (what a live monitor knows); the **offline** forest sees whole gestures.
    The decision threshold is chosen by leave-one-subject-out inside the training subjects
    (never on the subject being scored), maximising Matthews' correlation over frames.

Context (the gesture in force at each sample) comes from ctxlog's own segmentation or, for
comparison, from ground-truth gestures ("oracle context"). Frames are decimated to 30 Hz.
Training uses labelled clips only: frames outside every clip are unlabelled, not error-free.

scikit-learn conventions: ``fit(tracks, gestures, errors)``, learned state ends in ``_``,
``check_fitted`` (scikit-learn's ``check_is_fitted``); JSON persistence with ``to_json`` / ``from_json`` (the forests as node arrays).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.ensemble import RandomForestClassifier

from ..errors import ModelError
from .boosting import node_links_ok
from .constraints import MAX, MIN, SD, SD_FLOOR, SubtaskConstraints, parameter_values
from .estimator import check_fitted
from .features import UNLABELLED, Track, runs

FORMAT = 1
FRAME_RATE_HZ = 30.0
ERROR_PARAMETERS = ("x", "y", "z", "grasper", "speed")
ARMS = ("left", "right")
TRAIN_STEP = 6  # training frames every 6th 30 Hz frame (5 Hz, the published protocol's rate)
_THRESHOLDS = np.round(np.arange(0.2, 0.71, 0.025), 3)


def safe_labels(gestures: np.ndarray, errors: np.ndarray | None) -> np.ndarray:
    """Gesture ids where the clip is known error-free, ``UNLABELLED`` elsewhere (erroneous clips
    and frames outside every labelled clip)."""
    g = np.asarray(gestures, np.int64)
    if errors is None:
        return g.copy()
    return np.where(np.asarray(errors) == 0, g, UNLABELLED)


def matthews(y: np.ndarray, p: np.ndarray) -> float:
    """Matthews' correlation of boolean truth ``y`` and prediction ``p`` (0 where undefined)."""
    tp = float(np.sum(y & p))
    tn = float(np.sum(~y & ~p))
    fp = float(np.sum(~y & p))
    fn = float(np.sum(y & ~p))
    den = np.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
    return (tp * tn - fp * fn) / den if den > 0 else 0.0


class Envelope:
    """Error-free envelope per gesture (see the module docstring). Arrays indexed by gesture row.

    Attributes:
        gestures: int64[g] gesture ids.
        keys: ``"arm.parameter"`` per column.
        lo, hi, sd: float[g, p] error-free min, max (units of the parameter) and sd (floored).
        dur_median_s, dur_max_s: float[g] error-free clip durations (s).
        error_rate: float[g] fraction of the gesture's training clips that are erroneous.
    """

    def __init__(self, gestures: np.ndarray, keys: list[str], lo: np.ndarray, hi: np.ndarray,
                 sd: np.ndarray, dur_median_s: np.ndarray, dur_max_s: np.ndarray,
                 error_rate: np.ndarray) -> None:
        self.gestures = np.asarray(gestures, np.int64)
        self.keys = list(keys)
        self.lo, self.hi, self.sd = (np.asarray(a, float) for a in (lo, hi, sd))
        self.dur_median_s = np.asarray(dur_median_s, float)
        self.dur_max_s = np.asarray(dur_max_s, float)
        self.error_rate = np.asarray(error_rate, float)

    @classmethod
    def fit(cls, tracks: list[Track], gestures: list[np.ndarray], errors: list[np.ndarray | None],
            parameters: tuple[str, ...] = ERROR_PARAMETERS) -> Envelope:
        safe = [safe_labels(g, e) for g, e in zip(gestures, errors, strict=True)]
        if not any((s != UNLABELLED).any() for s in safe):
            raise ModelError("no error-free labelled clip in the training logs: the error-free "
                             "envelope needs at least one")
        cons = SubtaskConstraints(parameters=parameters, arms=ARMS).fit(tracks, safe)
        gs = cons.subtasks_
        keys = cons.keys
        st = cons.stats_
        lo, hi = st[:, :, MIN], st[:, :, MAX]
        sd = np.maximum(np.maximum(st[:, :, SD], st[:, :, SD_FLOOR]), 1e-9)  # NaN where no statistics
        durs: dict[int, list[float]] = {}
        n_clips: dict[int, list[int]] = {}
        for t, g, e in zip(tracks, gestures, errors, strict=True):
            s_, e_, v_ = runs(np.asarray(g))
            err = np.asarray(e) if e is not None else np.zeros(len(g), np.int64)
            for a, b, v in zip(s_, e_, v_, strict=True):
                if v == UNLABELLED:
                    continue
                bad = int(err[a:b].max()) if b > a else 0
                if bad < 0:
                    continue
                n_clips.setdefault(int(v), []).append(bad)
                if bad == 0:
                    durs.setdefault(int(v), []).append((int(t.t_ns[b - 1]) - int(t.t_ns[a])) / 1e9 + 1 / t.rate_hz)
        dmed = np.array([np.median(durs[g]) if g in durs else np.nan for g in gs])
        dmax = np.array([np.max(durs[g]) if g in durs else np.nan for g in gs])
        rate = np.array([np.mean(n_clips[g]) if g in n_clips else 0.0 for g in gs])
        return cls(gs, keys, lo, hi, sd, dmed, dmax, rate)

    def rows(self, ctx: np.ndarray) -> np.ndarray:
        """Row of each context id in the arrays, -1 where the gesture has no envelope."""
        ctx = np.asarray(ctx, np.int64)
        if not len(self.gestures):
            return np.full(len(ctx), -1, np.int64)
        i = np.clip(np.searchsorted(self.gestures, ctx), 0, len(self.gestures) - 1)
        return np.where(self.gestures[i] == ctx, i, -1)

    def to_json(self) -> dict[str, Any]:
        def clean(a: np.ndarray) -> list[Any]:
            return [None if not np.isfinite(x) else round(float(x), 9) for x in np.ravel(a)]
        return {"gestures": self.gestures.tolist(), "keys": self.keys, "lo": clean(self.lo),
                "hi": clean(self.hi), "sd": clean(self.sd), "dur_median_s": clean(self.dur_median_s),
                "dur_max_s": clean(self.dur_max_s), "error_rate": clean(self.error_rate)}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Envelope:
        g = np.asarray(doc["gestures"], np.int64)
        k = list(doc["keys"])

        def arr(name: str, shape: tuple[int, ...]) -> np.ndarray:
            return np.array([np.nan if x is None else x for x in doc[name]], float).reshape(shape)
        return cls(g, k, arr("lo", (len(g), len(k))), arr("hi", (len(g), len(k))),
                   arr("sd", (len(g), len(k))), arr("dur_median_s", (len(g),)),
                   arr("dur_max_s", (len(g),)), arr("error_rate", (len(g),)))


def _signals(track: Track, keys: list[str], idx: np.ndarray) -> np.ndarray:
    """float[len(idx), len(keys)] parameter values at the frames (NaN where an arm lacks one)."""
    out = np.full((len(idx), len(keys)), np.nan)
    cache: dict[tuple[int, str], Any] = {}
    for j, key in enumerate(keys):
        arm, p = key.split(".", 1)
        v = parameter_values(track, arm, p, cache)
        if v is not None:
            out[:, j] = v[idx]
    return out


def feature_names(env: Envelope) -> list[str]:
    return (["time_over_median", "time_over_max"] + [f"{k}.above_max_sd" for k in env.keys]
            + [f"{k}.below_min_sd" for k in env.keys]
            + ["left.grasper_travel_rad", "right.grasper_travel_rad", "left.mean_speed", "right.mean_speed",
               "gesture_error_rate", "history_log_duration_ratio", "history_over_max", "trial_mean_speed"])


def context_features(track: Track, ctx: np.ndarray, env: Envelope, *, causal: bool
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(frame sample indices int64[f], features float[f, n]) at 30 Hz for context ids ``ctx``
    (per native sample). Causal: each frame's features use the gesture's frames up to it."""
    idx = track.frame_index(FRAME_RATE_HZ)
    c = np.asarray(ctx, np.int64)[idx]
    sig = _signals(track, env.keys, idx)
    t = (track.t_ns[idx] - track.t_ns[idx[0]]) / 1e9 if len(idx) else np.zeros(0)
    dt = 1.0 / FRAME_RATE_HZ
    row = env.rows(c)
    known = row >= 0
    r = np.where(known, row, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        above = (sig - env.hi[r]) / env.sd[r]
        below = (env.lo[r] - sig) / env.sd[r]
    g_cols = [env.keys.index(k) if k in env.keys else None for k in ("left.grasper", "right.grasper")]
    s_cols = [env.keys.index(k) if k in env.keys else None for k in ("left.speed", "right.speed")]
    nf = len(feature_names(env))
    feats = np.zeros((len(idx), nf))
    starts, ends, _vals = runs(c)
    # the trial's history: how the gestures before this one went (duration against the error-free
    # median, outlasting every error-free clip), and the mean speed of both arms so far; offline,
    # the whole trial. A surgeon who has been slow so far is likelier to err now.
    speed = np.nanmean(np.column_stack([np.nan_to_num(sig[:, c_]) for c_ in s_cols if c_ is not None]), axis=1) \
        if any(c_ is not None for c_ in s_cols) else np.zeros(len(idx))
    trial_speed = np.cumsum(speed) / np.arange(1, len(idx) + 1) if causal else np.full(len(idx), speed.mean())
    ratios, overs = [], []
    for a, b in zip(starts, ends, strict=True):
        ri = r[a]
        d = t[b - 1] - t[a] + dt
        ok = known[a] and np.isfinite(env.dur_median_s[ri]) and env.dur_median_s[ri] > 0
        ratios.append(float(np.log(d / env.dur_median_s[ri])) if ok else np.nan)
        overs.append(float(d > env.dur_max_s[ri]) if ok else np.nan)
    ratios_a, overs_a = np.array(ratios), np.array(overs)
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        prev = slice(0, i) if causal else slice(None)
        rr, oo = ratios_a[prev], overs_a[prev]
        feats[a:b, -3] = float(np.nanmean(rr)) if np.isfinite(rr).any() else 0.0
        feats[a:b, -2] = float(np.nanmean(oo)) if np.isfinite(oo).any() else 0.0
    feats[:, -1] = trial_speed
    for a, b in zip(starts, ends, strict=True):
        sl = slice(a, b)
        el = t[sl] - t[a] + dt
        if not causal:
            el = np.full(b - a, t[b - 1] - t[a] + dt)
        ab, be = above[sl], below[sl]
        if causal:
            ab = np.fmax.accumulate(np.nan_to_num(ab, nan=-1e3), axis=0)
            be = np.fmax.accumulate(np.nan_to_num(be, nan=-1e3), axis=0)
        else:
            ab = np.repeat(np.nan_to_num(ab, nan=-1e3).max(axis=0, keepdims=True), b - a, 0)
            be = np.repeat(np.nan_to_num(be, nan=-1e3).max(axis=0, keepdims=True), b - a, 0)
        extra = []
        for col in g_cols:
            if col is None:
                extra.append(np.zeros(b - a))
                continue
            d = np.r_[0.0, np.abs(np.diff(np.nan_to_num(sig[sl, col])))]
            cum = np.cumsum(d)
            extra.append(cum if causal else np.full(b - a, cum[-1]))
        for col in s_cols:
            if col is None:
                extra.append(np.zeros(b - a))
                continue
            v = np.nan_to_num(sig[sl, col])
            mean = np.cumsum(v) / np.arange(1, b - a + 1)
            extra.append(mean if causal else np.full(b - a, mean[-1]))
        ri = r[a]
        feats[sl, 0] = el / env.dur_median_s[ri] if known[a] else 0.0
        feats[sl, 1] = el / env.dur_max_s[ri] if known[a] else 0.0
        k = len(env.keys)
        feats[sl, 2:2 + k] = np.clip(ab, -50, 1e3)
        feats[sl, 2 + k:2 + 2 * k] = np.clip(be, -50, 1e3)
        feats[sl, 2 + 2 * k:6 + 2 * k] = np.column_stack(extra)
        feats[sl, 6 + 2 * k] = env.error_rate[ri] if known[a] else 0.0
    feats[~known, :-3] = 0.0  # no envelope for this context (unlabelled / unseen gesture): no evidence
    return idx, np.nan_to_num(feats, nan=0.0, posinf=1e3, neginf=-50)


# --------------------------------------------------------------------------------------------
# Forests as arrays (the JSON model file holds no pickles)


def _check_trees(trees: Any, n_features: int, where: str) -> None:
    """A forest read from a model file: node arrays of one length, children inside the tree
    (pointing forward, so traversal ends), features inside the feature vector, finite
    thresholds and probabilities in [0, 1]."""
    if not isinstance(trees, list) or not trees:
        raise ModelError(f"{where}: expected a non-empty list of trees")
    for k, t in enumerate(trees):
        try:
            a = {f: np.asarray(t[f], float) for f in ("left", "right", "feature", "threshold", "p")}
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"{where}[{k}]: expected node arrays left, right, feature, threshold, p ({err})") from None
        n = len(a["left"])
        ok = (n > 0 and all(v.ndim == 1 and len(v) == n for v in a.values())
              and np.isfinite(a["threshold"]).all() and ((a["p"] >= 0) & (a["p"] <= 1)).all()
              and node_links_ok(a["left"], a["right"], a["feature"], n_features))
        if not ok:
            raise ModelError(f"{where}[{k}]: malformed tree (node arrays of one length, children after "
                             f"their parent and inside the tree, features < {n_features}, finite thresholds, "
                             "probabilities in [0, 1])")


TREE_ARRAYS = ("left", "right", "feature", "threshold", "p")  # a tree's node arrays, in the file's order


class _Forest:
    """A random forest as node arrays, one dict per tree: ``left`` / ``right`` int64[n] (child
    node, -1 at a leaf), ``feature`` int64[n] (column of the context features), ``threshold``
    float[n] (go left where the feature <= it), ``p`` float[n] (probability of class 1 at the
    node). Probabilities are vectorized over rows, with a loop over trees and depth."""

    def __init__(self, trees: list[dict[str, np.ndarray]]) -> None:
        self.trees = trees

    @classmethod
    def from_sklearn(cls, rf: RandomForestClassifier) -> _Forest:
        """The node arrays of a fitted forest (thresholds rounded to 1e-9, probabilities to 1e-6,
        as the model file keeps them)."""
        pos = list(rf.classes_).index(1) if 1 in rf.classes_ else None
        trees = []
        for est in rf.estimators_:
            tr = est.tree_
            val = tr.value[:, 0, :]
            p1 = val[:, pos] / val.sum(axis=1) if pos is not None else np.zeros(len(val))
            trees.append({"left": np.asarray(tr.children_left, np.int64), "right": np.asarray(tr.children_right, np.int64),
                          "feature": np.asarray(tr.feature, np.int64), "threshold": np.round(tr.threshold, 9),
                          "p": np.round(p1, 6)})
        return cls(trees)

    @classmethod
    def from_json(cls, trees: list[dict[str, list[Any]]]) -> _Forest:
        """From the model file's list of trees (checked by :func:`_check_trees` first)."""
        return cls([{k: np.asarray(v, float if k in ("threshold", "p") else np.int64) for k, v in t.items()}
                    for t in trees])

    def to_json(self) -> list[dict[str, list[Any]]]:
        """The model file's list of trees (node arrays as lists)."""
        return [{k: t[k].tolist() for k in (*TREE_ARRAYS, *(k for k in t if k not in TREE_ARRAYS))}
                for t in self.trees]

    def proba(self, x: np.ndarray) -> np.ndarray:
        if not self.trees:
            return np.zeros(len(x))
        acc = np.zeros(len(x))
        rows = np.arange(len(x))
        for t in self.trees:
            node = np.zeros(len(x), np.int64)
            while True:
                inner = t["left"][node] >= 0
                if not inner.any():
                    break
                f = np.where(inner, t["feature"][node], 0)
                go_left = x[rows, f] <= t["threshold"][node]
                node = np.where(inner, np.where(go_left, t["left"][node], t["right"][node]), node)
            acc += t["p"][node]
        return acc / len(self.trees)


# --------------------------------------------------------------------------------------------
# Detectors


def _training_frames(tracks: list[Track], gestures: list[np.ndarray], errors: list[np.ndarray | None],
                     env: Envelope, causal: bool, step: int = TRAIN_STEP
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(features, error label) of the labelled frames, every ``step``-th 30 Hz frame."""
    xs, ys = [], []
    for t, g, e in zip(tracks, gestures, errors, strict=True):
        if e is None:
            continue
        idx, f = context_features(t, g, env, causal=causal)
        y = np.asarray(e)[idx]
        m = (y >= 0) & (np.arange(len(idx)) % step == 0)
        xs.append(f[m])
        ys.append(y[m])
    if not xs or not sum(len(y) for y in ys):
        raise ModelError("no labelled clip frames to learn executional errors from (the logs need "
                         "/labels/error)")
    return np.vstack(xs), np.concatenate(ys).astype(np.int64)


class ExecutionalErrorDetector(BaseEstimator):
    """Per-frame executional-error probability from gesture context (see the module docstring).

    Args:
        parameters: monitored parameters of the envelope (keys of ``constraints.PARAMETERS``).
        n_estimators, min_samples_leaf, max_depth: the random forests' settings.
        threshold: decision threshold on the probability; None chooses it by inner
            leave-one-subject-out on the training subjects (needs >= 3 subjects, else 0.5).
        random_state: seed of the forests.

    Learned state: ``envelope_`` (:class:`Envelope`, arrays per gesture), ``forests_``
    ({"causal", "offline"} -> the forest as node arrays per tree), ``threshold_`` ({"causal",
    "offline"} -> float), ``inner_mcc_`` (the inner folds' best MCC per decoding, None without
    inner folds): small records keyed by decoding, read by name (``threshold_[decoding]``), as the
    model file stores them. JSON only at the file boundary (:meth:`to_json` / :meth:`from_json`).
    """

    _kind: ClassVar[str] = "ctxlog.ExecutionalErrorDetector"

    def __init__(self, parameters: tuple[str, ...] = ERROR_PARAMETERS, n_estimators: int = 60,
                 min_samples_leaf: int = 10, max_depth: int | None = 8, threshold: float | None = None,
                 random_state: int = 0) -> None:
        self.parameters = parameters
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.max_depth = max_depth
        self.threshold = threshold
        self.random_state = random_state

    def _forest(self) -> RandomForestClassifier:
        return RandomForestClassifier(n_estimators=self.n_estimators, min_samples_leaf=self.min_samples_leaf,
                                      max_depth=self.max_depth, random_state=self.random_state, n_jobs=1)

    def fit(self, tracks: list[Track], gestures: list[np.ndarray], errors: list[np.ndarray | None]
            ) -> ExecutionalErrorDetector:
        """Learn from ``tracks`` with ground-truth gesture ids and error labels (per sample,
        1 erroneous / 0 error-free / -1 unlabelled; None for a log without error labels).
        The forests learn on the ground-truth gestures as context (training on a segmenter's
        cross-fitted output instead was measured and was no better on unseen subjects)."""
        env = Envelope.fit(tracks, gestures, errors, tuple(self.parameters))
        forests: dict[str, _Forest] = {}
        thr: dict[str, float] = {}
        mcc: dict[str, float | None] = {}
        subjects = [t.subject for t in tracks]
        for mode in ("causal", "offline"):
            x, y = _training_frames(tracks, gestures, errors, env, causal=mode == "causal")
            rf = self._forest().fit(x, y)
            forests[mode] = _Forest.from_sklearn(rf)
            if self.threshold is not None:
                thr[mode], mcc[mode] = float(self.threshold), None
            else:
                thr[mode], mcc[mode] = self._inner_threshold(tracks, gestures, errors, subjects, mode)
        self.envelope_ = env
        self.forests_ = forests
        self.threshold_ = thr
        self.inner_mcc_ = mcc
        return self

    def _inner_threshold(self, tracks: list[Track], gestures: list[np.ndarray], errors: list[np.ndarray | None],
                         subjects: list[str], mode: str) -> tuple[float, float | None]:
        """Threshold maximising MCC on out-of-fold frames of the training subjects themselves."""
        subs = sorted({s for s, e in zip(subjects, errors, strict=True) if e is not None})
        if len(subs) < 3:
            return 0.5, None
        ys, ps = [], []
        for s in subs:
            tr = [i for i, x in enumerate(subjects) if x != s]
            te = [i for i, x in enumerate(subjects) if x == s and errors[i] is not None]
            env = Envelope.fit([tracks[i] for i in tr], [gestures[i] for i in tr], [errors[i] for i in tr],
                               tuple(self.parameters))
            x, y = _training_frames([tracks[i] for i in tr], [gestures[i] for i in tr],
                                       [errors[i] for i in tr], env, causal=mode == "causal")
            rf = self._forest().fit(x, y)
            xt, yt = _training_frames([tracks[i] for i in te], [gestures[i] for i in te],
                                         [errors[i] for i in te], env, causal=mode == "causal")
            pos = list(rf.classes_).index(1) if 1 in rf.classes_ else None
            ps.append(rf.predict_proba(xt)[:, pos] if pos is not None else np.zeros(len(xt)))
            ys.append(yt)
        y = np.concatenate(ys).astype(bool)
        p = np.concatenate(ps)
        scores = [matthews(y, p >= th) for th in _THRESHOLDS]
        best = int(np.argmax(scores))
        return float(_THRESHOLDS[best]), float(scores[best])

    def frame_proba(self, track: Track, ctx: np.ndarray, *, causal: bool,
                    features: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(frame sample indices, probability of an executional error per frame) at 30 Hz."""
        check_fitted(self, ["envelope_", "forests_", "threshold_"])
        idx, f = features if features is not None else context_features(track, ctx, self.envelope_, causal=causal)
        return idx, self.forests_["causal" if causal else "offline"].proba(f)

    def predict_proba(self, track: Track, ctx: np.ndarray, *, causal: bool,
                      features: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """float[n] per native sample: the latest earlier frame's probability, 0 where the
        context has no envelope."""
        idx, p = self.frame_proba(track, ctx, causal=causal, features=features)
        j = np.clip(np.searchsorted(idx, np.arange(len(track)), side="right") - 1, 0, len(idx) - 1)
        return p[j]

    def predict(self, track: Track, ctx: np.ndarray, *, causal: bool) -> np.ndarray:
        """bool[n]: an executional error is predicted at the sample."""
        p = self.predict_proba(track, ctx, causal=causal)
        return p >= self.threshold_["causal" if causal else "offline"]

    def reasons(self, track: Track, ctx: np.ndarray, a: int, b: int, *, causal: bool,
                features: tuple[np.ndarray, np.ndarray] | None = None) -> list[str]:
        """Plain reasons for a predicted error in samples [a, b) of one gesture: what exceeds the
        gesture's error-free envelope (duration, parameters by sd). ``features``: the track's
        ``context_features`` for ``ctx`` when the caller has them already."""
        check_fitted(self, ["envelope_", "forests_", "threshold_"])
        env = self.envelope_
        idx, f = features if features is not None else context_features(track, ctx, env, causal=causal)
        sel = (idx >= a) & (idx < b)
        if not sel.any():
            return []
        last = f[np.flatnonzero(sel)[-1]]
        out = []
        if last[0] > 1.5:
            out.append(f"lasted {last[0]:.1f}x the error-free median duration")
        if last[1] > 1.0:
            out.append("longer than every error-free clip of this gesture")
        k = len(env.keys)
        ex = [(last[2 + j], f"{env.keys[j]} {last[2 + j]:.1f} sd above the error-free max") for j in range(k)]
        ex += [(last[2 + k + j], f"{env.keys[j]} {last[2 + k + j]:.1f} sd below the error-free min")
               for j in range(k)]
        out += [txt for v, txt in sorted(ex, reverse=True)[:3] if v >= 0.1]
        if not out:
            out.append(f"gesture pattern resembles erroneous training clips (error rate "
                       f"{last[6 + 2 * k]:.0%} of this gesture in training)")
        return out

    def to_json(self) -> dict[str, Any]:
        check_fitted(self, ["envelope_", "forests_", "threshold_"])
        return {"format": FORMAT, "kind": self._kind,
                "params": {"parameters": list(self.parameters), "n_estimators": self.n_estimators,
                           "min_samples_leaf": self.min_samples_leaf, "max_depth": self.max_depth,
                           "threshold": self.threshold, "random_state": self.random_state},
                "state": {"envelope_": self.envelope_.to_json(),
                          "forests_": {m: f.to_json() for m, f in self.forests_.items()},
                          "threshold_": self.threshold_, "inner_mcc_": self.inner_mcc_,
                          "feature_names": feature_names(self.envelope_)}}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> ExecutionalErrorDetector:
        if doc.get("kind") != cls._kind or doc.get("format") != FORMAT:
            raise ModelError(f"expected {cls._kind} v{FORMAT}, got {doc.get('kind')!r} v{doc.get('format')!r}")
        p = dict(doc.get("params", {}))
        p["parameters"] = tuple(p.get("parameters", ERROR_PARAMETERS))
        d = cls(**p)
        try:
            st = doc["state"]
            d.envelope_ = Envelope.from_json(st["envelope_"])
            n_feat = len(feature_names(d.envelope_))
            for mode in ("causal", "offline"):
                _check_trees(st["forests_"][mode], n_feat, f"state.error_detector.state.forests_.{mode}")
            d.forests_ = {m: _Forest.from_json(f) for m, f in st["forests_"].items()}
            d.threshold_ = {k: float(v) for k, v in st["threshold_"].items()}
            d.inner_mcc_ = st.get("inner_mcc_", {})
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"error detector state malformed: {err}") from err
        return d


class MinMaxErrorMonitor(BaseEstimator):
    """The study's min/max rule on the error-free envelope (the baseline; see the module docstring).

    Args:
        parameters: monitored parameters.
        margin_sd: bounds widened by this many sd (0 = the error-free min and max).
        duration: also flag a gesture that outlasts every error-free clip of it.
    """

    def __init__(self, parameters: tuple[str, ...] = ERROR_PARAMETERS, margin_sd: float = 0.0,
                 duration: bool = True) -> None:
        self.parameters = parameters
        self.margin_sd = margin_sd
        self.duration = duration

    def fit(self, tracks: list[Track], gestures: list[np.ndarray], errors: list[np.ndarray | None]
            ) -> MinMaxErrorMonitor:
        self.envelope_ = Envelope.fit(tracks, gestures, errors, tuple(self.parameters))
        return self

    def predict(self, track: Track, ctx: np.ndarray, *, causal: bool = True) -> np.ndarray:
        """bool[n]: flagged samples. The rule is causal by nature (a sample's flag uses the
        sample and the time since its gesture began); ``causal=False`` flags a whole gesture
        in which any sample is flagged."""
        check_fitted(self, ["envelope_"])
        env = self.envelope_
        idx = track.frame_index(FRAME_RATE_HZ)
        c = np.asarray(ctx, np.int64)[idx]
        row = env.rows(c)
        r = np.where(row >= 0, row, 0)
        sig = _signals(track, env.keys, idx)
        k = float(self.margin_sd)
        with np.errstate(invalid="ignore"):
            out = ((sig > env.hi[r] + k * env.sd[r]) | (sig < env.lo[r] - k * env.sd[r])).any(axis=1)
        t = (track.t_ns[idx] - track.t_ns[idx[0]]) / 1e9
        starts, ends, _ = runs(c)
        for a, b in zip(starts, ends, strict=True):
            if self.duration:
                el = t[a:b] - t[a] + 1 / FRAME_RATE_HZ
                out[a:b] |= el > env.dur_max_s[r[a]]
            if not causal:
                out[a:b] = out[a:b].any()
        out &= row >= 0
        j = np.clip(np.searchsorted(idx, np.arange(len(track)), side="right") - 1, 0, len(idx) - 1)
        return out[j]


__all__ = [
    "ERROR_PARAMETERS",
    "Envelope",
    "ExecutionalErrorDetector",
    "MinMaxErrorMonitor",
    "context_features",
    "feature_names",
    "matthews",
    "safe_labels",
]
