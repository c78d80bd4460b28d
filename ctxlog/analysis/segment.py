"""Segmentation of a log's kinematics into subtasks (or gestures), several methods, one interface.

Every segmenter follows the scikit-learn conventions (params stored by ``__init__``, ``fit``
returns self, learned state ends in ``_``) plus JSON persistence::

    seg = make_segmenter("hmm").fit(tracks, labels)   # labels: per-sample ids, one array per track
    ids = seg.predict(track)                          # int64[n]: offline (whole-log) decoding
    ids_live = seg.predict_causal(track)              # int64[n]: past samples only
    doc = seg.to_json(); seg2 = segmenter_from_json(doc)

Methods:

``hmm`` (default)
    A hidden semi-Markov model decoded over frames at ``frame_rate_hz`` (30 Hz). Emissions
    (``emission``) are class-conditional Gaussians in the space of a shrinkage LDA fitted on
    causal windowed kinematic features (joints, Cartesian position, grasper, orientation and
    their velocities; see :func:`ctxlog.analysis.features.frame_features`), or (``"boosted"``,
    :data:`MONITOR_PARAMS`, ``ctxlog learn``'s default, with ``relative=True``: each arm's position
    from where it started and the vector between the tool tips) the scaled likelihood of gradient-boosted
    trees on those features and their recent changes (:mod:`ctxlog.analysis.boosting`); either
    is tempered by ``emission_weight``.
    Durations are negative-binomial (each label is a chain of sub-states fitted to the mean and
    variance of the demonstrated durations). The label grammar (which label follows which, how a
    trial starts and ends) is learned from the labelled demonstrations, so repeated gesture
    sequences (knot tying: G12 G13 G14 G15 G12 ... G11) work as well as a fixed subtask order.
    Offline: Viterbi; causal: forward filtering (argmax of the filtered label marginal). Both are
    vectorized over states with a Python loop over frames (30 Hz, not 1 kHz).

    ``grasper_gate=True`` (:data:`MONITOR_PARAMS`, ``ctxlog learn``'s default) reads the grasper
    for context without
    letting a grasper fault choose the context around itself: a first decode without the grasper
    and the jaw joints gives the grasper-free context; a frame's emissions include the grasper
    only where every arm's grasper angle lies in the range the demonstrations show for that
    context or the label that can follow it (and has stayed there for the features' memory,
    :meth:`FrameFeatures.memory_frames`); elsewhere the frame is judged without it. A jaw
    forced open while carrying lies outside both "carrying" ranges, so the context stays put.

``paper``
    The study's baseline: a Dirichlet-process ``BayesianGaussianMixture`` (10 components, full
    covariance) fitted on each log's min-max-scaled left-arm joint positions with 4 consecutive
    samples stacked; component changes are candidate boundaries, kept at least 100 native samples
    apart, then pruned to the known number of subtasks by the nearest reference transitions
    (median fraction of the trajectory at each boundary in the demonstrations). Downsampled to
    ``frame_rate_hz`` (30 Hz) for speed; logs without joint positions (JIGSAWS) use the left
    arm's position, orientation and grasper instead. Its causal mode is not defined by the
    study; ``predict_causal`` returns the offline result and says so in ``causal_supported``.
"""

from __future__ import annotations

import itertools
import warnings
from collections import Counter
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator

from ..errors import InputError, ModelError
from ..log import Kinematics
from .boosting import BoostedTrees, Lags, lag_frames
from .estimator import check_fitted
from .features import (
    UNLABELLED,
    FrameFeatures,
    Track,
    expand_to_samples,
    frame_features,
    grasper_joints,
    runs,
)

# The monitor's segmenter, as `ctxlog learn` fits it by default (the jaw joints that mirror the
# grasper are excluded with it, found per data set by grasper_joints)
MONITOR_PARAMS: dict[str, Any] = {"exclude": [], "grasper_gate": True, "relative": True, "emission": "boosted",
                                  "emission_weight": 1.0}
FEATURE_NORMALIZE = ("none", "log", "both")  # the hmm's feature normalizations, one feature set each
NORMALIZE = (*FEATURE_NORMALIZE, "ensemble")  # HSMMSegmenter's normalize: one of them, or all three averaged
ENSEMBLE = ("none", "log")  # normalize="ensemble": the members fitted beside the segmenter's own "both"
UNLABELLED_LOG_RATIO = -30.0  # boosted emissions: the unlabelled state's log scaled likelihood (never chosen)
# frame features by track and settings (id of the track, rate, excluded signals, relative): (the
# track, frame indices, features), computed once per decoding for all the segmenters that ask
# (HSMMSegmenter._features)
SharedFeatures = dict[tuple[Any, ...], tuple[Track, np.ndarray, np.ndarray]]
FORMAT = 7  # 1: the paper segmenter's sequence_ / fractions_ as lists (read and migrated); 2: no grasper gate;
# 3: no boosted emissions (read as emission="gaussian"); 4: no relative features (read as relative=False);
# 5: the boosted trees' node arrays as lists of numbers (read as they are; 6 packs them, the same bits);
# 6: no ensemble members (read as members_ = None)


# --------------------------------------------------------------------------------------------
# Metrics


def segment_overlap(pred: np.ndarray, gt: np.ndarray) -> float:
    """The study's "Jaccard": mean over ground-truth segments of |pred ∩ gt| / |gt|."""
    s, e, v = runs(gt)
    cov = [float(np.mean(pred[a:b] == c)) for a, b, c in zip(s, e, v, strict=True) if c != UNLABELLED]
    return float(np.mean(cov)) if cov else float("nan")


def frame_accuracy(pred: np.ndarray, gt: np.ndarray) -> float:
    m = gt != UNLABELLED
    return float(np.mean(pred[m] == gt[m])) if m.any() else float("nan")


def mean_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean over ground-truth classes of |pred=c ∧ gt=c| / |pred=c ∨ gt=c| (labelled samples)."""
    m = gt != UNLABELLED
    p, g = pred[m], gt[m]
    ious = [float(np.sum((p == c) & (g == c)) / np.sum((p == c) | (g == c))) for c in np.unique(g)]
    return float(np.mean(ious)) if ious else float("nan")


def transition_errors_s(pred: np.ndarray, gt: np.ndarray, t_ns: np.ndarray) -> list[float]:
    """|time of each ground-truth boundary - nearest predicted boundary| in s."""
    gb = np.flatnonzero(gt[1:] != gt[:-1]) + 1
    pb = np.flatnonzero(pred[1:] != pred[:-1]) + 1
    if len(gb) == 0 or len(pb) == 0:
        return []
    tb, tp = t_ns[gb], t_ns[pb]
    j = np.clip(np.searchsorted(tp, tb), 1, len(tp) - 1) if len(tp) > 1 else np.zeros(len(tb), int)
    d = np.minimum(np.abs(tp[j] - tb), np.abs(tp[np.maximum(j - 1, 0)] - tb))
    return (d / 1e9).tolist()


def signed_transition_errors_s(pred: np.ndarray, gt: np.ndarray, t_ns: np.ndarray) -> dict[str, list[float]]:
    """Per ground-truth transition ``"a->b"``: predicted minus true boundary time (s) of the
    nearest predicted ``a -> b`` boundary (> 0: the segmenter was late). A transition the
    prediction never makes is left out (a miss, not an error of known size)."""
    out: dict[str, list[float]] = {}
    gb = np.flatnonzero(gt[1:] != gt[:-1]) + 1
    pb = np.flatnonzero(pred[1:] != pred[:-1]) + 1
    for k in gb:
        a, b = int(gt[k - 1]), int(gt[k])
        if UNLABELLED in (a, b):
            continue
        m = pb[(pred[pb - 1] == a) & (pred[pb] == b)]
        if len(m):
            d = (t_ns[m] - t_ns[k]) / 1e9
            out.setdefault(f"{a}->{b}", []).append(float(d[np.argmin(np.abs(d))]))
    return out


def median_durations_s(labels: list[np.ndarray], t_ns: list[np.ndarray], stat: str = "median"
                       ) -> dict[int, float]:
    """Median (``stat="min"`` / ``"max"``: shortest / longest) duration (s) of each label's runs
    over the demonstrations."""
    d: dict[int, list[float]] = {}
    for y, t in zip(labels, t_ns, strict=True):
        st, en, v = runs(np.asarray(y))
        for a, b, c in zip(st, en, v, strict=True):
            if c != UNLABELLED:
                d.setdefault(int(c), []).append((t[b - 1] - t[a]) / 1e9)
    reduce: dict[str, Callable[[list[float]], Any]] = {"median": np.median, "min": np.min, "max": np.max}
    f = reduce[stat]
    return {c: float(f(x)) for c, x in d.items()}


def scores(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    return {"overlap": segment_overlap(pred, gt), "accuracy": frame_accuracy(pred, gt),
            "iou": mean_iou(pred, gt)}


# --------------------------------------------------------------------------------------------
# Reference transitions and label grammar (shared by the model file and the segmenters)


def label_sequence(ids: np.ndarray) -> list[int]:
    """Labels in order of appearance of their runs (unlabelled runs skipped)."""
    _, _, v = runs(ids)
    return [int(x) for x in v if x != UNLABELLED]


def reference_transitions(labels: list[np.ndarray]) -> dict[str, Any]:
    """Template label sequence and the median fraction of the trajectory at each boundary.

    The template is the most common sequence among the demonstrations with the median number
    of segments (for a fixed-order task: its subtask order).
    """
    seqs = [label_sequence(y) for y in labels]
    seqs_ok = [s for s in seqs if s]
    if not seqs_ok:
        raise ModelError("no labelled demonstrations: reference transitions need ground-truth labels")
    med = int(np.median([len(s) for s in seqs_ok]))
    cands = [tuple(s) for s in seqs_ok if len(s) == med] or [tuple(min(seqs_ok, key=lambda s: abs(len(s) - med)))]
    template = list(Counter(cands).most_common(1)[0][0])
    fracs = []
    for y, s in zip(labels, seqs, strict=True):
        if s != template:
            continue
        st, _, v = runs(y)
        st = st[v != UNLABELLED]
        fracs.append(st[1:] / len(y))
    return {"sequence": template, "fractions": np.median(np.array(fracs), axis=0).tolist() if fracs else []}


# --------------------------------------------------------------------------------------------
# Base


class Segmenter(BaseEstimator):
    """Interface: ``fit(tracks, labels) -> self``, ``predict(track)``, ``predict_causal(track)``.

    scikit-learn's estimator contract (:mod:`ctxlog.analysis.estimator`): ``get_params`` /
    ``set_params`` / ``clone`` from the ``__init__`` signature, learned state (the ``_state``
    names, all ending in ``_``) set by ``fit`` or ``from_json``, ``NotFittedError`` before.

    Every segmenter keeps the training logs' label names as arrays: ``labels_`` int64[L] (label
    ids, in the order the logs named them) and ``label_names_`` str[L]; :meth:`label_name` looks
    one up, :meth:`names` gives the ``{id: name}`` view, and the model file stores them as the
    object ``names_`` (``{"id": name}``, that order)."""

    name: ClassVar[str] = ""
    causal_supported: ClassVar[bool] = True
    # the learned attributes; the model file's state keys are the same, in this order, except
    # that ``labels_`` and ``label_names_`` are written as one object ``names_`` ({"id": name})
    _state: ClassVar[tuple[str, ...]] = ()

    def _check_fitted(self) -> None:
        check_fitted(self, self._state)

    @classmethod
    def _file_keys(cls) -> list[str]:
        """The state keys of the model file, in their order (:attr:`_state` with ``names_`` for
        ``labels_`` / ``label_names_``)."""
        out: list[str] = []
        for k in cls._state:
            k = "names_" if k in ("labels_", "label_names_") else k
            if k not in out:
                out.append(k)
        return out

    def _set_label_names(self, names: dict[int, str]) -> None:
        """``labels_`` int64[L] and ``label_names_`` str[L] from ``{label id: name}``, in its order."""
        self.labels_ = np.array([int(k) for k in names], np.int64)
        self.label_names_ = np.array([str(v) for v in names.values()], dtype=object)

    def label_name(self, label: int, default: str | None = None) -> str:
        """The training logs' name of label id ``label``; ``default`` (None: ``str(label)``) for
        a label they did not name."""
        self._check_fitted()
        hit = np.flatnonzero(self.labels_ == int(label))
        if len(hit):
            return str(self.label_names_[hit[0]])
        return str(label) if default is None else default

    def names(self) -> dict[int, str]:
        """Readable view of the label names, ``{label id: name}`` (the model file's ``names_``)."""
        self._check_fitted()
        return {int(k): str(v) for k, v in zip(self.labels_.tolist(), self.label_names_.tolist(), strict=True)}

    def fit(self, tracks: list[Track], labels: list[np.ndarray]) -> Segmenter:
        raise NotImplementedError

    def predict(self, track: Track) -> np.ndarray:
        raise NotImplementedError

    def predict_causal(self, track: Track) -> np.ndarray:
        return self.predict(track)

    def predict_both(self, track: Track) -> tuple[np.ndarray, np.ndarray]:
        """(offline, causal) ids, sharing what both decodings need. Without a causal mode the
        causal ids are the offline ones (computed once)."""
        off = self.predict(track)
        return off, (self.predict_causal(track) if self.causal_supported else off)

    def to_json(self) -> dict[str, Any]:
        self._check_fitted()
        return {"format": FORMAT, "kind": type(self).__name__, "method": self.name,
                "params": self.get_params(),
                "state": {k: {str(i): n for i, n in self.names().items()} if k == "names_" else _to_jsonable(getattr(self, k))
                          for k in self._file_keys()}}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Segmenter:
        """The segmenter of a model file's ``segmenter`` part (formats 1 to 7: see the subclasses)."""
        if doc.get("kind") != cls.__name__ or doc.get("format") not in range(1, FORMAT + 1):
            raise ModelError(f"expected a {cls.__name__} v1 to v{FORMAT} segmenter, got {doc.get('kind')!r} "
                             f"v{doc.get('format')!r}")
        seg = cls(**doc.get("params", {}))
        for k in cls._file_keys():
            if k not in doc.get("state", {}):
                raise ModelError(f"{cls.__name__}: state key {k!r} missing from the model file")
            if k != "names_":
                setattr(seg, k, _from_jsonable(doc["state"][k]))
                continue
            names = doc["state"][k]
            if not isinstance(names, dict):
                raise ModelError(f"{cls.__name__}: state key 'names_' is not an object of label names")
            try:
                seg._set_label_names({int(i): str(n) for i, n in names.items()})  # JSON object keys are strings
            except ValueError as err:
                raise ModelError(f"{cls.__name__}: state key 'names_' has a label id that is not an integer "
                                 f"({err})") from None
        return seg


def _to_jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return {"ndarray": v.tolist(), "dtype": str(v.dtype)}
    if isinstance(v, dict):
        return {str(k): _to_jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_to_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _from_jsonable(v: Any) -> Any:
    if isinstance(v, dict) and set(v) == {"ndarray", "dtype"}:
        return np.asarray(v["ndarray"], dtype=v["dtype"])
    if isinstance(v, dict):
        return {k: _from_jsonable(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_from_jsonable(x) for x in v]
    return v


# --------------------------------------------------------------------------------------------
# Default: hidden semi-Markov model with LDA-Gaussian emissions


class HSMMSegmenter(Segmenter):
    """Hidden semi-Markov segmenter (method ``hmm``); see the module docstring.

    Args:
        frame_rate_hz: decoding rate (frames per second; native samples are decimated to it).
        emission_weight: exponent on the emission likelihoods (frames are correlated, so < 1).
        max_substates: cap on the sub-state chain length per label (duration model).
        shrinkage: LDA covariance shrinkage (a float in [0, 1], or "auto" = Ledoit-Wolf).
        cov_reg: ridge added to the per-label covariances in LDA space.
        transition_floor: probability given to label transitions never seen in training.
        exclude: signal groups left out of the features ("grasper", "joints", ...).
        end_floor: probability of starting / ending a log with a label no demonstration started /
            ended with (offline decoding only; tiny values make the task's first and last label hard).
        normalize: ``"log"`` standardizes every feature by the log's own running mean and sd
            (over the frames so far, so it stays causal), the same in fitting and in both
            decodings: a surgeon whose tools work a few centimetres elsewhere, or faster, is then
            compared by the shape of the motion rather than by its absolute place. The first
            ``warmup_s`` seconds give zeros (no evidence yet). ``"both"``: the raw features and
            the standardized ones side by side (twice the columns), so the emissions pick per
            split where the absolute value tells and where the log's own scale does.
            ``"ensemble"``: three segmenters, fitted alike on the same logs with ``both``
            (this one's own features), ``none`` and ``log`` (:attr:`members_`, each with its
            own grasper gate); a frame's emission is the mean of the three's (gated) tempered
            log-likelihoods, decoded once over the shared duration model and grammar (the
            labels give all three the same). No choice among the three is made, so none is
            tuned on the logs scored; it costs three emission passes.
            ``"none"`` (default): the raw features (model files written before this option
            load with it).
        warmup_s: seconds of frames before the running statistics are used.
        grasper_gate: read the grasper only where it is plausible for the grasper-free
            context (see the module docstring); ignored when ``exclude`` drops the grasper.
        emission: ``"gaussian"`` (default): the LDA-Gaussian emissions; ``"boosted"``: boosted
            trees on the features and their recent changes (:mod:`ctxlog.analysis.boosting`),
            their scaled likelihood tempered by ``emission_weight``.
        relative: add each arm's position relative to its first frame and the vector between the
            tool tips to the features (:func:`ctxlog.analysis.features.frame_features`), so that
            where a surgeon's tools work matters less than how they move. Default False (model
            files written before this option load with it); :data:`MONITOR_PARAMS` sets it.
    """

    name = "hmm"
    _state = ("states_", "labels_", "label_names_", "feat_mean_", "feat_scale_", "proj_", "proj_offset_",
              "means_", "covs_", "dur_m_", "dur_q_", "trans_", "start_", "end_", "gate_", "boost_", "members_")

    def __init__(self, frame_rate_hz: float = 30.0, emission_weight: float = 0.4,
                 max_substates: int = 12, shrinkage: str | float = 0.7, cov_reg: float = 1e-3,
                 transition_floor: float = 1e-4, exclude: list[str] | None = None,
                 end_floor: float = 1e-4, normalize: str = "none", warmup_s: float = 1.0,
                 grasper_gate: bool = False, emission: str = "gaussian", relative: bool = False) -> None:
        self.frame_rate_hz = frame_rate_hz
        self.emission_weight = emission_weight
        self.max_substates = max_substates
        self.shrinkage = shrinkage
        self.cov_reg = cov_reg
        self.transition_floor = transition_floor
        self.exclude = exclude
        self.end_floor = end_floor
        self.normalize = normalize
        self.warmup_s = warmup_s
        self.grasper_gate = grasper_gate
        self.emission = emission
        self.relative = relative

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Segmenter:
        params = doc.get("params", {})
        if isinstance(params, dict) and "normalize" not in params:  # written before per-log normalization
            doc = {**doc, "params": {**params, "normalize": "none"}}
        if "gate_" not in doc.get("state", {}):  # written before the grasper gate
            doc = {**doc, "state": {**doc.get("state", {}), "gate_": None}}
        if "boost_" not in doc.get("state", {}):  # written before boosted emissions
            doc = {**doc, "state": {**doc.get("state", {}), "boost_": None}}
        if "members_" not in doc.get("state", {}):  # written before the ensemble (format 6 and earlier)
            doc = {**doc, "state": {**doc.get("state", {}), "members_": None}}
        gate, boost, members = doc["state"]["gate_"], doc["state"]["boost_"], doc["state"]["members_"]
        seg = super().from_json({**doc, "state": {**doc["state"], "gate_": None, "boost_": None, "members_": None}})
        if gate is not None:
            seg.gate_ = GrasperGate.from_json(gate)  # type: ignore[attr-defined]
        if (members is None) != (seg.normalize != "ensemble"):  # type: ignore[attr-defined]
            raise ModelError(f"hmm segmenter: normalize={seg.normalize!r} "  # type: ignore[attr-defined]
                             f"{'without' if members is None else 'with'} ensemble members in state.members_")
        if members is not None:
            seg.members_ = [HSMMSegmenter.from_json(m) for m in members]  # type: ignore[attr-defined]
            for i, m in enumerate(seg.members_):  # type: ignore[attr-defined]
                if not np.array_equal(m.states_, seg.states_):  # type: ignore[attr-defined]
                    raise ModelError(f"segmenter.state.members_[{i}]: states {m.states_.tolist()}, the "
                                     f"segmenter has {seg.states_.tolist()}")  # type: ignore[attr-defined]
        if (boost is None) != (seg.emission != "boosted"):  # type: ignore[attr-defined]
            raise ModelError(f"hmm segmenter: emission={seg.emission!r} "  # type: ignore[attr-defined]
                             f"{'without' if boost is None else 'with'} boosted trees in state.boost_")
        if boost is not None:
            seg.boost_ = BoostedTrees.from_json(boost, "segmenter.state.boost_")  # type: ignore[attr-defined]
            if seg.boost_.n_features != seg.feat_mean_.shape[0]:  # type: ignore[attr-defined]
                raise ModelError(f"segmenter.state.boost_: trees on {seg.boost_.n_features} features, "  # type: ignore[attr-defined]
                                 f"the segmenter has {seg.feat_mean_.shape[0]}")  # type: ignore[attr-defined]
        return seg

    def to_json(self) -> dict[str, Any]:
        doc = super().to_json()
        doc["state"]["gate_"] = None if self.gate_ is None else self.gate_.to_json()
        doc["state"]["boost_"] = None if self.boost_ is None else self.boost_.to_json()
        doc["state"]["members_"] = None if self.members_ is None else [m.to_json() for m in self.members_]
        return doc

    def _features(self, track: Track, shared: SharedFeatures | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(frame indices, features) as the emissions see them (normalized per log, see above).
        ``shared``: frame features by track and settings, filled and reused by the segmenters of
        one decoding (an ensemble's members and their gates ask for the same two per track)."""
        args = self.feature_settings()
        key = (id(track), *args)  # the entry keeps the track alive, so no other track takes its id
        got = None if shared is None else shared.get(key)
        if got is None:
            got = (track, *frame_features(track, *args))
            if shared is not None:
                shared[key] = got
        _, idx, X = got
        return idx, self.pipeline()(X)

    def feature_settings(self) -> tuple[float, tuple[str, ...], bool]:
        """The arguments after the track of :func:`~ctxlog.analysis.features.frame_features` for
        this segmenter (frame rate in Hz, excluded signals, relative features): what it reads of a log."""
        return self.frame_rate_hz, tuple(self.exclude or ()), bool(self.relative)

    def pipeline(self) -> FeaturePipeline:
        """What the emissions see of the frame features, as a running state (frames pushed in
        blocks): the per-log normalization, then (boosted emissions) the recent changes."""
        if self.normalize not in NORMALIZE:
            raise ModelError(f"hmm: normalize must be one of {', '.join(NORMALIZE)}, got {self.normalize!r}")
        if self.emission not in ("gaussian", "boosted"):
            raise ModelError(f"hmm: emission must be 'gaussian' or 'boosted', got {self.emission!r}")
        lags = lag_frames(self.frame_rate_hz) if self.emission == "boosted" else ()
        own = self._own_normalize()
        return FeaturePipeline(RunningNormalizer(own != "none", round(self.warmup_s * self.frame_rate_hz)),
                               Lags(lags), Lags(lags) if own == "both" else None)

    def _own_normalize(self) -> str:
        """The normalization of this segmenter's own features (an ensemble's own are ``both``)."""
        return "both" if self.normalize == "ensemble" else self.normalize

    # -- fitting -------------------------------------------------------------------------

    def fit(self, tracks: list[Track], labels: list[np.ndarray]) -> HSMMSegmenter:
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        if not tracks or len(tracks) != len(labels):
            raise ModelError(f"fit needs one label array per track, got {len(tracks)} tracks and "
                             f"{len(labels)} label arrays")
        Xs, ys = [], []
        for tr, y in zip(tracks, labels, strict=True):
            idx, X = self._features(tr)
            Xs.append(X)
            ys.append(np.asarray(y)[idx])
        d = {X.shape[1] for X in Xs}
        if len(d) != 1:
            raise ModelError(f"training logs carry different kinematic fields (feature widths {sorted(d)})")
        X_all, y_all = np.concatenate(Xs), np.concatenate(ys)
        states = np.unique(y_all)
        names: dict[int, str] = {}
        for tr in tracks:
            names.update(tr.label_names)
        names.setdefault(UNLABELLED, "unlabelled")
        mean = X_all.mean(axis=0)
        scale = X_all.std(axis=0)
        scale[scale < 1e-12] = 1.0
        Xn = (X_all - mean) / scale
        n_comp = int(min(len(states) - 1, Xn.shape[1]))
        lda = LinearDiscriminantAnalysis(solver="eigen", shrinkage=self.shrinkage, n_components=n_comp)
        lda.fit(Xn, y_all)
        z0 = lda.transform(np.zeros((1, Xn.shape[1])))[0]
        W = lda.transform(np.eye(Xn.shape[1])) - z0
        Z = Xn @ W + z0
        means, covs = [], []
        for s in states:
            zs = Z[y_all == s]
            means.append(zs.mean(axis=0))
            c = np.cov(zs.T) if len(zs) > 1 else np.eye(Z.shape[1])
            c = np.atleast_2d(c) + self.cov_reg * np.eye(Z.shape[1])
            covs.append(c)
        S = len(states)
        pos = {int(s): i for i, s in enumerate(states)}
        # durations (frames) and grammar
        durs: dict[int, list[int]] = {int(s): [] for s in states}
        trans = np.zeros((S, S))
        start = np.zeros(S)
        end = np.zeros(S)
        for y in ys:
            st, en, v = runs(y)
            for a, b, c in zip(st, en, v, strict=True):
                durs[int(c)].append(int(b - a))
            vi = [pos[int(c)] for c in v]
            start[vi[0]] += 1
            end[vi[-1]] += 1
            for i, j in itertools.pairwise(vi):
                trans[i, j] += 1
        m_arr, q_arr = np.zeros(S, int), np.zeros(S)
        for s, i in pos.items():
            ds = np.asarray(durs[s], float)
            mu = max(ds.mean(), 1.0)
            var = ds.var() if len(ds) > 1 else mu**2 / 4
            q = 1.0 / (1.0 + max(var, 1e-6) / mu)
            m = int(np.clip(round(mu * q), 1, self.max_substates))
            m = max(1, min(m, int(0.5 * ds.min())))
            m_arr[i] = m
            q_arr[i] = min(m / mu, 0.999)
        self.states_ = states.astype(np.int64)
        self._set_label_names({int(k): v for k, v in names.items() if k in pos})
        self.feat_mean_, self.feat_scale_ = mean, scale
        self.proj_, self.proj_offset_ = W, z0
        self.means_, self.covs_ = np.array(means), np.array(covs)
        self.dur_m_, self.dur_q_ = m_arr, q_arr
        self.trans_, self.start_, self.end_ = trans, start, end
        self.boost_ = None
        if self.emission == "boosted":  # on the labelled frames (see emission_loglik)
            lab = y_all != UNLABELLED
            self.boost_ = BoostedTrees.fit(X_all[lab], y_all[lab])
        self.gate_ = None
        if self.grasper_gate and "grasper" not in (self.exclude or ()):
            self.gate_ = GrasperGate.fit(self, tracks, labels)
        self.members_ = None
        if self.normalize == "ensemble":
            self.members_ = [HSMMSegmenter(**{**self.get_params(), "normalize": m}).fit(tracks, labels)
                             for m in ENSEMBLE]
        return self

    # -- decoding ------------------------------------------------------------------------

    def frame_loglik(self, track: Track, shared: SharedFeatures | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(frame sample indices, log-likelihood float[m, S] per label), tempered; every signal
        (the grasper ungated: see :meth:`decoding_loglik`); this segmenter's own features only
        (an ensemble's members are averaged in :meth:`decoding_loglik`). ``shared``: see
        :meth:`_features`."""
        self._check_fitted()
        idx, X = self._features(track, shared)
        return idx, self.emission_loglik(X, track.path)

    def decoding_loglik(self, track: Track, shared: SharedFeatures | None = None
                        ) -> tuple[np.ndarray, dict[bool, np.ndarray]]:
        """(frame sample indices, {causal: log-likelihood float[m, S]}) as the decoders use
        them: with a grasper gate, each frame's row is the every-signal one where the gate is
        open and the grasper-free one where it is shut; the gate follows the grasper-free
        Viterbi path offline (``False``) and its forward filter causally (``True``). An
        ensemble's rows are the mean of its members' and its own (:func:`ensemble_mean`); they
        and the gates compute each set of frame features once (``shared``, see :meth:`_features`)."""
        shared = {} if shared is None else shared
        idx, ll = self.frame_loglik(track, shared)
        if self.gate_ is None:
            out = {False: ll, True: ll}
        else:
            st1 = self.gate_.stage1
            _, ll1 = st1.frame_loglik(track, shared)
            g = self.gate_.grasper(track, idx)
            out = {}
            for causal in (False, True):
                ctx = st1._filter(ll1) if causal else st1._viterbi(ll1)
                open_, _ = self.gate_.open(g, ctx, -(1 << 62))
                out[causal] = np.where(open_[:, None], ll, ll1)
        if self.members_ is None:
            return idx, out
        each = [m.decoding_loglik(track, shared)[1] for m in self.members_] + [out]
        return idx, {c: ensemble_mean([e[c] for e in each]) for c in (False, True)}

    def emission_loglik(self, X: np.ndarray, where: str = "features") -> np.ndarray:
        """Tempered log-likelihood float[m, S] per label of feature rows ``X`` (float[m, d], as
        :meth:`_features` gives them: :func:`~ctxlog.analysis.features.frame_features`, normalized)."""
        self._check_fitted()
        if X.shape[1] != self.feat_mean_.shape[0]:
            raise ModelError(f"{where}: {X.shape[1]} kinematic features, the model was trained on "
                             f"{self.feat_mean_.shape[0]} (different arms or fields)")
        if self.boost_ is not None:  # scaled likelihood: log p(label | x) - log p(label)
            # frames outside every labelled clip carry some gesture nobody named: the trees learn the
            # named ones only, and the unlabelled state stays in the grammar without being chosen
            ll = np.full((len(X), len(self.states_)), UNLABELLED_LOG_RATIO)
            ll[:, np.searchsorted(self.states_, self.boost_.classes)] = self.boost_.log_proba(X) - self.boost_.log_prior
            return self.emission_weight * ll
        Z = ((X - self.feat_mean_) / self.feat_scale_) @ self.proj_ + self.proj_offset_
        ll = np.empty((len(Z), len(self.states_)))
        for i, (mu, L, logdet) in enumerate(self._cholesky()):
            r = np.linalg.solve(L, (Z - mu).T)
            ll[:, i] = -0.5 * np.sum(r * r, axis=0) - logdet
        return self.emission_weight * ll

    def _cholesky(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """Per label (mean, Cholesky factor of its covariance, half its log-determinant),
        computed once per fitted ``covs_`` (a live monitor asks at every frame)."""
        memo = self.__dict__.get("_chol_memo")
        if memo is None or memo[0] is not self.covs_ or memo[1] is not self.means_:
            fac = []
            for mu, c in zip(self.means_, self.covs_, strict=True):
                L = np.linalg.cholesky(c)
                fac.append((mu, L, np.log(np.diag(L)).sum()))
            memo = self.__dict__["_chol_memo"] = (self.covs_, self.means_, fac)
        return memo[2]

    def _expanded(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(log A [N, N], log start [N], log end [N], label index of each sub-state [N])."""
        S = len(self.states_)
        m = self.dur_m_.astype(int)
        off = np.r_[0, np.cumsum(m)[:-1]]
        N = int(m.sum())
        lab = np.repeat(np.arange(S), m)
        floor = self.transition_floor
        T = self.trans_ + floor * (1 - np.eye(S))
        T = T / np.maximum(T.sum(axis=1, keepdims=True), 1e-300)
        A = np.zeros((N, N))
        for s in range(S):
            q = self.dur_q_[s]
            for k in range(m[s]):
                i = off[s] + k
                A[i, i] = 1 - q
                if k + 1 < m[s]:
                    A[i, i + 1] = q
                else:
                    A[i, off] += q * T[s]
        st = np.zeros(N)
        ef = self.end_floor
        st[off] = (self.start_ + ef) / (self.start_ + ef).sum()
        en = np.full(N, ef)
        en[off + m - 1] = (self.end_ + ef) / (self.end_ + ef).sum()
        with np.errstate(divide="ignore"):
            return np.log(A), np.log(st), np.log(en), lab

    def _chain(self) -> Chain:
        """The expanded chain of :meth:`_expanded` and what the recursions derive from it,
        computed once per fitted chain (both decodings, the posteriors and a live monitor's
        filter ask for it): kept while the fitted arrays are the same objects and the floors the
        same values, as :meth:`_cholesky` keeps its factors (a refit or a new array rebuilds it)."""
        arrays = (self.trans_, self.dur_m_, self.dur_q_, self.start_, self.end_, self.states_)
        floors = (float(self.transition_floor), float(self.end_floor))
        memo = self.__dict__.get("_chain_memo")
        if memo is None or memo[1] != floors or any(a is not b for a, b in zip(memo[0], arrays, strict=True)):
            memo = self.__dict__["_chain_memo"] = (arrays, floors, Chain(*self._expanded(), len(self.states_)))
        return memo[2]

    def _viterbi(self, ll: np.ndarray) -> np.ndarray:
        """Most likely label path. The expanded chain is sparse (a sub-state is entered from
        itself, its predecessor in the duration chain, or the last sub-states of other labels),
        so each step maximises over each state's few predecessors (in index order, the first
        maximum wins, as over the dense matrix; a state no predecessor reaches gets 0)."""
        ch = self._chain()
        lab = ch.lab
        B = ll[:, lab]
        Tn, N = B.shape
        if np.isnan(B).any() or np.isposinf(B).any():  # NaN (and +inf + -inf) ordering: the dense recursion
            return lab[self._viterbi_dense(ch.logA, ch.logs, ch.loge, B)]
        P, W = ch.P, ch.W
        # per step: the best predecessor of every state (its slot in P) and that path's score;
        # the predecessors themselves and the unreachable states (score -inf) after the loop
        slot = np.zeros((Tn, N), np.intp)
        best = np.zeros((Tn, N))
        d = np.full(N + 1, -np.inf)  # the scores, and the padding slot's -inf
        dN = d[:N]
        np.add(ch.logs, B[0], out=dN)
        rows = np.arange(N)
        for t in range(1, Tn):
            cand = d[P]
            cand += W
            k = slot[t] = cand.argmax(axis=1)
            b = best[t] = cand[rows, k]
            np.add(b, B[t], out=dN)
        psi = P[rows, slot]
        psi[best == -np.inf] = 0
        path = np.empty(Tn, np.int64)
        path[-1] = int((dN + ch.loge).argmax())
        for t in range(Tn - 1, 0, -1):
            path[t - 1] = psi[t, path[t]]
        return lab[path]

    @staticmethod
    def _viterbi_dense(logA: np.ndarray, logs: np.ndarray, loge: np.ndarray, B: np.ndarray) -> np.ndarray:
        Tn, N = B.shape
        psi = np.empty((Tn, N), np.int32)
        delta = logs + B[0]
        for t in range(1, Tn):
            cand = delta[:, None] + logA
            psi[t] = np.argmax(cand, axis=0)
            delta = cand[psi[t], np.arange(N)] + B[t]
        path = np.empty(Tn, np.int64)
        path[-1] = int(np.argmax(delta + loge))
        for t in range(Tn - 1, 0, -1):
            path[t - 1] = psi[t, path[t]]
        return path

    def _filter(self, ll: np.ndarray) -> np.ndarray:
        return ForwardFilter(self).step(ll)

    def _posterior(self, ll: np.ndarray, causal: bool) -> np.ndarray:
        """Label marginals float[m, S] per frame: filtered p(label_t | frames <= t) when
        ``causal`` (forward recursion only), smoothed p(label_t | all frames) otherwise."""
        ch = self._chain()
        B = ch.emissions(ll)
        alphas, _ = ch.forward(B)
        if causal:
            return alphas @ ch.onehot
        return ch.smooth(alphas, B) @ ch.onehot

    def posterior(self, track: Track, causal: bool) -> np.ndarray:
        """Per native sample, the probability of each label (columns in ``states_`` order):
        the forward-filtered marginal (past samples only, held from the last decoded frame) when
        ``causal``, the forward-backward smoothed marginal of the nearest frame otherwise."""
        idx, ll = self.decoding_loglik(track)
        P = self._posterior(ll[causal], causal)
        j = expand_to_samples(idx, np.arange(len(idx)), len(track), causal=causal)
        return P[j]

    def predict(self, track: Track) -> np.ndarray:
        idx, ll = self.decoding_loglik(track)
        return expand_to_samples(idx, self.states_[self._viterbi(ll[False])], len(track), causal=False)

    def predict_causal(self, track: Track) -> np.ndarray:
        idx, ll = self.decoding_loglik(track)
        return expand_to_samples(idx, self.states_[self._filter(ll[True])], len(track), causal=True)

    def predict_both(self, track: Track) -> tuple[np.ndarray, np.ndarray]:
        """``(predict(track), predict_causal(track))`` from one feature / emission pass."""
        idx, ll = self.decoding_loglik(track)
        return (expand_to_samples(idx, self.states_[self._viterbi(ll[False])], len(track), causal=False),
                expand_to_samples(idx, self.states_[self._filter(ll[True])], len(track), causal=True))

    def predict_both_posterior(self, track: Track) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``predict_both(track)`` plus ``posterior(track, False)`` and ``posterior(track, True)``
        (float[n, S], columns in ``states_`` order), from one feature / emission pass."""
        idx, ll = self.decoding_loglik(track)
        frames = np.arange(len(idx))
        j_off = expand_to_samples(idx, frames, len(track), causal=False)
        j_cau = expand_to_samples(idx, frames, len(track), causal=True)
        ch = self._chain()
        alphas, causal = ch.forward(ch.emissions(ll[True]), labels=True)  # the filter's labels and marginals at once
        return (self.states_[self._viterbi(ll[False])][j_off], self.states_[causal][j_cau],
                self._posterior(ll[False], False)[j_off], (alphas @ ch.onehot)[j_cau])

    def causal_decoder(self, rate_hz: float) -> CausalDecoder:
        """The causal decoding as a running state for a live monitor (see :class:`CausalDecoder`)."""
        self._check_fitted()
        return CausalDecoder(self, rate_hz)


def ensemble_mean(lls: list[np.ndarray]) -> np.ndarray:
    """The ensemble's emission: the mean of its segmenters' log-likelihoods float[m, S] (the
    members, then the segmenter itself; one function for the offline and the live decoding, so
    they agree bit for bit)."""
    return np.mean(lls, axis=0)


class FeaturePipeline:
    """The normalization and the lags of :meth:`HSMMSegmenter.pipeline`, one running state.
    With ``raw_lags`` (``normalize="both"``) the rows are ``[raw_lags(X), lags(norm(X))]``: the
    raw features and their changes, then the standardized ones and theirs."""

    def __init__(self, norm: RunningNormalizer, lags: Lags, raw_lags: Lags | None = None) -> None:
        self.norm, self.lags, self.raw_lags = norm, lags, raw_lags

    def __call__(self, X: np.ndarray) -> np.ndarray:
        Z = self.lags(self.norm(X))
        return Z if self.raw_lags is None else np.concatenate([self.raw_lags(X), Z], axis=1)


class RunningNormalizer:
    """``normalize="log"``: each feature standardized by the log's own running mean and sd up
    to the frame (0 during the first ``warmup`` frames, clipped to +-10). Pushing a log's frames
    in any blocks gives the one-push result: the running sums are carried from block to block
    and added in order. ``on=False`` passes the features through."""

    def __init__(self, on: bool, warmup: int) -> None:
        self.on, self.warmup = on, warmup
        self.n = 0
        self.s1: np.ndarray | None = None  # running sums of X and X * X after the last frame
        self.s2: np.ndarray | None = None

    def __call__(self, X: np.ndarray) -> np.ndarray:
        if not self.on:
            return X
        z = np.zeros((1, X.shape[1]))
        c1 = np.cumsum(np.concatenate([z if self.s1 is None else self.s1, X]), axis=0)[1:]
        c2 = np.cumsum(np.concatenate([z if self.s2 is None else self.s2, X * X]), axis=0)[1:]
        n = np.arange(self.n + 1, self.n + len(X) + 1)[:, None]
        mu = c1 / n
        var = c2 / n - mu**2
        sd = np.sqrt(np.maximum(var, 0.0))
        Z = (X - mu) / np.where(sd > 1e-9, sd, 1.0)
        Z[: max(0, self.warmup - self.n)] = 0.0
        self.n += len(X)
        if len(X):
            self.s1, self.s2 = c1[-1:], c2[-1:]
        return np.clip(Z, -10.0, 10.0)


class Chain:
    """The expanded chain of a fitted :class:`HSMMSegmenter` (:meth:`HSMMSegmenter._expanded`)
    and the recursions over it: the forward filter and the forward-backward smoother (the
    scaled recursions, normalized at every frame), and the predecessor lists of the sparse
    Viterbi.

    Attributes:
        logA, logs, loge, lab: the chain (log transitions [N, N], log start and end [N], label
            index of each sub-state [N]).
        A, start: their exponentials; onehot: float[N, S], sub-state -> label.
        P, W: int64[N, K] predecessors of each state (padded with the slot ``N``) and their log
            transition weights (-inf in the padding).
    """

    def __init__(self, logA: np.ndarray, logs: np.ndarray, loge: np.ndarray, lab: np.ndarray, n_labels: int) -> None:
        self.logA, self.logs, self.loge, self.lab = logA, logs, loge, lab
        self.A, self.start = np.exp(logA), np.exp(logs)
        N = len(lab)
        self.onehot = np.zeros((N, n_labels))
        self.onehot[np.arange(N), lab] = 1
        fin = np.isfinite(logA)
        K = max(int(fin.sum(axis=0).max()), 1) if N else 1
        self.P = np.full((N, K), N, np.int64)
        self.W = np.full((N, K), -np.inf)
        for j in range(N):
            pj = np.flatnonzero(fin[:, j])
            self.P[j, : len(pj)], self.W[j, : len(pj)] = pj, logA[pj, j]

    def emissions(self, ll: np.ndarray) -> np.ndarray:
        """Per-frame emission likelihoods float[m, N] of the sub-states, scaled by each frame's
        largest label likelihood (``ll`` float[m, S], log)."""
        return np.exp(ll[:, self.lab] - ll.max(axis=1, keepdims=True))

    def forward(self, B: np.ndarray, alpha: np.ndarray | None = None, *, labels: bool = False
                ) -> tuple[np.ndarray, np.ndarray | None]:
        """The filtered sub-state distributions float[m, N] of the frames with emissions ``B``
        float[m, N] after the distribution ``alpha`` (None: the log's start), and with ``labels``
        each frame's label index (argmax of its label marginal; else None). A frame no state
        explains (all zero) gets the uniform distribution."""
        Tn, N = B.shape
        alphas = np.empty((Tn, N))
        out = np.empty(Tn, np.int64) if labels else None
        prev = alpha
        for t in range(Tn):
            a = alphas[t]
            if prev is None:
                np.multiply(self.start, B[t], out=a)
            else:
                np.matmul(prev, self.A, out=a)
                a *= B[t]
            tot = np.add.reduce(a)
            if tot > 0:
                a /= tot
            else:
                a[:] = 1 / N
            if out is not None:
                out[t] = (a @ self.onehot).argmax()
            prev = a
        return alphas, out

    def smooth(self, alphas: np.ndarray, B: np.ndarray) -> np.ndarray:
        """The smoothed sub-state distributions float[m, N] (forward-backward) from the forward
        pass ``alphas`` of the emissions ``B`` (the log's end weighs the last frame)."""
        Tn, N = B.shape
        betas = np.empty((Tn, N))
        beta = np.exp(self.loge - self.loge.max())
        for t in range(Tn - 1, -1, -1):
            betas[t] = beta
            beta = self.A @ (B[t] * beta)
            tb = np.add.reduce(beta)
            beta = beta / tb if tb > 0 else np.full(N, 1 / N)
        post = alphas * betas
        tot = post.sum(axis=1)
        ok = tot > 0
        post[ok] /= tot[ok, None]
        post[~ok] = 1 / N
        return post


class ForwardFilter:
    """The causal decoder of :class:`HSMMSegmenter` as a running state: :meth:`step` takes the
    emission log-likelihoods of the next frames and returns their labels (argmax of the
    filtered label marginal). Stepping a log's frames in any blocks gives
    ``predict_causal``'s frame labels (it is the same recursion)."""

    def __init__(self, seg: HSMMSegmenter) -> None:
        self.chain = seg._chain()
        self.alpha: np.ndarray | None = None  # filtered sub-state distribution after the last frame

    def step(self, ll: np.ndarray) -> np.ndarray:
        """Label indices (into ``states_``) int64[m] of the next ``m`` frames, ``ll`` float[m, S]."""
        alphas, out = self.chain.forward(self.chain.emissions(ll), self.alpha, labels=True)
        if len(alphas):
            self.alpha = alphas[-1].copy()
        assert out is not None
        return out


class GrasperGate:
    """When the grasper may speak for the context (``HSMMSegmenter(grasper_gate=True)``).

    Attributes:
        stage1: the grasper-free segmenter (same parameters, the grasper and the jaw joints
            that mirror it excluded; an ensemble's own normalization, ``both``) whose context
            the grasper is checked against.
        arms: the arms whose grasper is checked.
        lo, hi: float[arm, S] grasper angle range (rad) per arm and label: the labelled
            training frames' 1st to 99th percentile, widened by a tenth of the arm's 1-99 %
            range over all labels (fixed a priori, not tuned); for the frames outside every
            labelled clip, the whole range the demonstrations reach, widened alike.
        allowed: bool[S, S], label i's context admits label j's range (j == i or j can follow i).
        hold: frames the gate stays shut after the last implausible frame (the features' memory).
    """

    QUANTILE = 0.01
    WIDEN = 0.1

    def __init__(self, stage1: HSMMSegmenter, arms: list[str], lo: np.ndarray, hi: np.ndarray,
                 allowed: np.ndarray, hold: int) -> None:
        self.stage1, self.arms, self.lo, self.hi, self.allowed, self.hold = stage1, arms, lo, hi, allowed, hold

    @classmethod
    def fit(cls, seg: HSMMSegmenter, tracks: list[Track], labels: list[np.ndarray]) -> GrasperGate | None:
        arms = [a for a in ("left", "right")
                if all(a in t.arms and t.arms[a].grasper_angle is not None for t in tracks)]
        if not arms:
            return None
        jaws = [f"joint:{j}" for j in grasper_joints(tracks)]
        params = {**seg.get_params(), "exclude": [*(seg.exclude or ()), "grasper", *jaws], "grasper_gate": False,
                  "normalize": seg._own_normalize()}  # an ensemble's members have gates of their own
        stage1 = HSMMSegmenter(**params).fit(tracks, labels)
        S = len(seg.states_)
        lo, hi = np.zeros((len(arms), S)), np.zeros((len(arms), S))
        frames = [t.frame_index(seg.frame_rate_hz) for t in tracks]
        ys = np.concatenate([np.asarray(y)[i] for y, i in zip(labels, frames, strict=True)])
        lab = ys != UNLABELLED
        for a, arm in enumerate(arms):
            g = np.concatenate([t.arms[arm].grasper_angle[i] for t, i in zip(tracks, frames, strict=True)])  # type: ignore[index]
            ref = g[lab] if lab.any() else g
            widen = cls.WIDEN * float(np.diff(np.quantile(ref, [cls.QUANTILE, 1 - cls.QUANTILE]))[0])
            for k, s in enumerate(seg.states_):
                # frames outside every labelled clip: any angle the demonstrations reach
                v = g if s == UNLABELLED else g[ys == s]
                q = (0.0, 1.0) if s == UNLABELLED else (cls.QUANTILE, 1 - cls.QUANTILE)
                lo[a, k], hi[a, k] = np.quantile(v, q[0]) - widen, np.quantile(v, q[1]) + widen
        allowed = (seg.trans_ > 0) | np.eye(S, dtype=bool)
        hold = FrameFeatures(tracks[0].rate_hz, seg.frame_rate_hz).memory_frames()
        return cls(stage1, arms, lo, hi, allowed, hold)

    def grasper(self, track: Track, idx: np.ndarray) -> np.ndarray:
        """float[m, arm] grasper angles (rad) of the frames ``idx``."""
        return np.stack([track.arms[a].grasper_angle[idx] for a in self.arms], axis=1)  # type: ignore[index]

    def open(self, g: np.ndarray, ctx: np.ndarray, last_shut: int, first: int = 0) -> tuple[np.ndarray, int]:
        """(bool[m] gate open per frame, the last shut frame's number) for frames ``first ..
        first + m - 1`` with grasper angles ``g`` float[m, arm] and grasper-free context ``ctx``
        (label indices int[m]); ``last_shut`` carries the state from the previous frames."""
        inside = np.ones((len(g), self.lo.shape[1]), bool)
        for a in range(len(self.arms)):
            inside &= (g[:, a:a + 1] >= self.lo[a]) & (g[:, a:a + 1] <= self.hi[a])
        ok = (inside & self.allowed[ctx]).any(axis=1)
        n = first + np.arange(len(g))
        if not len(g):
            return np.zeros(0, bool), last_shut
        # the last shut frame so far: a frame's own number where implausible, else the carried one
        shut = np.maximum.accumulate(np.where(ok, last_shut, n))
        return n - shut >= self.hold, int(shut[-1])

    def to_json(self) -> dict[str, Any]:
        return {"stage1": self.stage1.to_json(), "arms": self.arms, "lo": _to_jsonable(self.lo),
                "hi": _to_jsonable(self.hi), "allowed": _to_jsonable(self.allowed), "hold": int(self.hold)}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> GrasperGate:
        stage1 = HSMMSegmenter.from_json(doc["stage1"])
        return cls(stage1, list(doc["arms"]), _from_jsonable(doc["lo"]), _from_jsonable(doc["hi"]),  # type: ignore[arg-type]
                   _from_jsonable(doc["allowed"]), int(doc["hold"]))


class CausalDecoder:
    """:meth:`HSMMSegmenter.predict_causal` as a running state: :meth:`push` takes the next
    frames' samples and returns their label indices (into ``states_``). Pushing a log's frames
    in any blocks gives ``predict_causal``'s frame labels (the same features, normalization,
    gate and forward recursion)."""

    def __init__(self, seg: HSMMSegmenter, rate_hz: float) -> None:
        self.seg = seg
        self.ff = FrameFeatures(rate_hz, seg.frame_rate_hz, tuple(seg.exclude or ()), bool(seg.relative))
        self.norm = seg.pipeline()
        self.filt = ForwardFilter(seg)
        g = seg.gate_
        self.stage1: CausalDecoder | None = None if g is None else CausalDecoder(g.stage1, rate_hz)
        # an ensemble's members: their features, normalization and gate (their filters unused)
        self.members = [CausalDecoder(m, rate_hz) for m in seg.members_ or ()]
        self.last_shut = -(1 << 62)
        self.n = 0

    def _loglik(self, t_ns: np.ndarray, arms: dict[str, Kinematics], idx: np.ndarray) -> np.ndarray:
        """The decoding's log-likelihoods float[b, S] of the next frames (gated; an ensemble's mean)."""
        seg = self.seg
        ll = seg.emission_loglik(self.norm(self.ff.push(t_ns, arms, idx)), "live kinematics")
        if self.stage1 is not None and seg.gate_ is not None:
            s1 = self.stage1
            ll1 = s1.seg.emission_loglik(s1.norm(s1.ff.push(t_ns, arms, idx)), "live kinematics")
            ctx = s1.filt.step(ll1)
            g = np.stack([arms[a].grasper_angle[idx] for a in seg.gate_.arms], axis=1)  # type: ignore[index]
            open_, self.last_shut = seg.gate_.open(g, ctx, self.last_shut, self.n)
            ll = np.where(open_[:, None], ll, ll1)
        self.n += len(idx)
        if not self.members:
            return ll
        return ensemble_mean([m._loglik(t_ns, arms, idx) for m in self.members] + [ll])

    def push(self, t_ns: np.ndarray, arms: dict[str, Kinematics], idx: np.ndarray) -> np.ndarray:
        """Label indices int64[b] of the next ``b`` frames: times ``t_ns`` and rows ``idx`` of ``arms``."""
        return self.filt.step(self._loglik(t_ns, arms, idx))


# --------------------------------------------------------------------------------------------
# The study's baseline


def _paper_signal(track: Track, idx: np.ndarray) -> np.ndarray:
    kin = track.arms["left"] if "left" in track.arms else next(iter(track.arms.values()))
    if kin.joint_positions is not None:
        return kin.joint_positions[idx]
    if kin.position is None:
        raise InputError(f"{track.path}: arm without joint positions or position; the paper segmenter "
                         "needs one of them")
    parts = [kin.position[idx]]
    if kin.orientation is not None:
        parts.append(kin.orientation[idx])
    if kin.grasper_angle is not None:
        parts.append(kin.grasper_angle[idx][:, None])
    return np.concatenate(parts, axis=1)


class PaperSegmenter(Segmenter):
    """The study's DP-GMM transition segmenter (method ``paper``); see the module docstring.

    Args:
        n_components: mixture components (upper bound for the Dirichlet process).
        stack: consecutive samples stacked into one observation.
        min_gap_samples: minimum distance between boundaries, in native samples.
        frame_rate_hz: rate the joints are downsampled to before clustering.
        max_iter: variational EM iterations.
        random_state: seed of the mixture's initialization.
    """

    name = "paper"
    causal_supported = False
    _state = ("sequence_", "fractions_", "labels_", "label_names_")

    def __init__(self, n_components: int = 10, stack: int = 4, min_gap_samples: int = 100,
                 frame_rate_hz: float = 30.0, max_iter: int = 100, random_state: int = 0) -> None:
        self.n_components = n_components
        self.stack = stack
        self.min_gap_samples = min_gap_samples
        self.frame_rate_hz = frame_rate_hz
        self.max_iter = max_iter
        self.random_state = random_state

    def fit(self, tracks: list[Track], labels: list[np.ndarray]) -> PaperSegmenter:
        ref = reference_transitions(labels)
        self.sequence_ = np.asarray(ref["sequence"], np.int64).reshape(-1)
        self.fractions_ = np.asarray(ref["fractions"], float).reshape(-1)
        names: dict[int, str] = {}
        for tr in tracks:
            names.update(tr.label_names)
        self._set_label_names(names)
        return self

    def boundaries(self, track: Track) -> np.ndarray:
        """Candidate boundaries (native sample indices) from the DP-GMM component changes."""
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.mixture import BayesianGaussianMixture

        idx = track.frame_index(self.frame_rate_hz)
        X = _paper_signal(track, idx)
        lo, hi = X.min(axis=0), X.max(axis=0)
        X = (X - lo) / np.where(hi - lo > 1e-12, hi - lo, 1.0)
        k = self.stack
        if len(X) <= k + self.n_components:
            return np.zeros(0, np.int64)
        Xs = np.concatenate([X[i:len(X) - k + 1 + i] for i in range(k)], axis=1)
        bgm = BayesianGaussianMixture(n_components=self.n_components, covariance_type="full",
                                      weight_concentration_prior_type="dirichlet_process",
                                      max_iter=self.max_iter, random_state=self.random_state,
                                      reg_covar=1e-5)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            comp = bgm.fit_predict(Xs)
        ch = np.flatnonzero(comp[1:] != comp[:-1]) + 1
        cand = idx[ch]
        kept: list[int] = []
        for c in cand.tolist():
            if (not kept or c - kept[-1] >= self.min_gap_samples) and c >= self.min_gap_samples:
                kept.append(c)
        return np.asarray(kept, np.int64)

    def predict(self, track: Track) -> np.ndarray:
        self._check_fitted()
        n = len(track)
        cand = self.boundaries(track)
        chosen: list[int] = []
        avail = list(cand.tolist())
        for f in self.fractions_.tolist():
            target = f * n
            if avail:
                j = int(np.argmin([abs(c - target) for c in avail]))
                chosen.append(avail.pop(j))
            else:
                chosen.append(int(target))
        b = np.sort(np.asarray(chosen, np.int64))
        seg = np.searchsorted(b, np.arange(n), side="right")
        return self.sequence_[np.clip(seg, 0, len(self.sequence_) - 1)]

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Segmenter:
        seg: Any = super().from_json(doc)
        seg.sequence_ = np.asarray(seg.sequence_, np.int64).reshape(-1)  # lists in format 1
        seg.fractions_ = np.asarray(seg.fractions_, float).reshape(-1)
        return seg


METHODS: dict[str, type[Segmenter]] = {"hmm": HSMMSegmenter, "paper": PaperSegmenter}
DEFAULT_METHOD = "hmm"


def make_segmenter(method: str = DEFAULT_METHOD, **params: Any) -> Segmenter:
    cls = METHODS.get(method)
    if cls is None:
        raise ModelError(f"unknown segmentation method {method!r}; choose one of {sorted(METHODS)}")
    return cls(**params)


def segmenter_from_json(doc: dict[str, Any]) -> Segmenter:
    cls = METHODS.get(str(doc.get("method")))
    if cls is None:
        raise ModelError(f"model file names an unknown segmentation method {doc.get('method')!r}")
    return cls.from_json(doc)


__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "MONITOR_PARAMS",
    "Chain",
    "ForwardFilter",
    "HSMMSegmenter",
    "PaperSegmenter",
    "RunningNormalizer",
    "Segmenter",
    "frame_accuracy",
    "label_sequence",
    "make_segmenter",
    "mean_iou",
    "median_durations_s",
    "reference_transitions",
    "scores",
    "segment_overlap",
    "segmenter_from_json",
    "signed_transition_errors_s",
    "transition_errors_s",
]
