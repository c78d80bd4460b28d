"""Boosted-tree emissions for the HSMM segmenter (``HSMMSegmenter(emission="boosted")``).

A scikit-learn :class:`~sklearn.ensemble.GradientBoostingClassifier` learns p(label | frame
features) from the demonstrations; the segmenter's emission is the scaled likelihood
``log p(label | x) - log p(label)`` (the hybrid HMM's classifier-as-emission, Bourlard & Morgan),
so the duration model and the label grammar stay the HSMM's. The features are the causal
frame features of :func:`~ctxlog.analysis.features.frame_features` (normalized as the segmenter
normalizes them) and their changes over the last :data:`LAGS_S` seconds (:class:`Lags`: past
frames only, so the causal decoder stays causal).

The fitted trees are kept as node arrays (``left``, ``right``, ``feature``, ``threshold``,
``value``; every tree of every boosting stage and class in one set of arrays), read from the
classifier's public ``estimators_[i, k].tree_`` once; a model file stores the node arrays as
packed arrays (:func:`~ctxlog.analysis.jsonfile.pack_array`: base64 of the little-endian int64 /
float64 bytes, the same bits; files of model format 5 and earlier hold JSON lists of numbers and
load as well), no pickle. :meth:`BoostedTrees.log_proba` walks every tree at once, level by level (the trees are
at most :data:`MAX_DEPTH` deep), and equals the classifier's ``predict_proba`` (tested).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ModelError
from .jsonfile import pack_array, unpack_array

LAGS_S = (1 / 3, 1.0)  # s: the feature changes over these spans join the features
# The classifier's settings, fixed a priori (sklearn's defaults but for a row and column subsample,
# which make it fast and less tied to the training surgeons, and a minimum leaf of 20 frames).
N_STAGES = 100
MAX_DEPTH = 4
LEARNING_RATE = 0.1
SUBSAMPLE = 0.5
MIN_SAMPLES_LEAF = 20
RANDOM_STATE = 0
TRAIN_STEP = 2  # every second frame trains the trees (15 Hz: neighbouring 30 Hz frames are nearly the same)
NODE_INTS = ("left", "right", "feature")  # the node arrays a model file packs as int64
NODE_FLOATS = ("threshold", "value")  # and as float64
ROWS = 128  # frames walked through the trees at once (their node arrays stay in the CPU's cache)


def lag_frames(frame_rate_hz: float) -> tuple[int, ...]:
    """:data:`LAGS_S` in frames at ``frame_rate_hz`` (at least 1)."""
    return tuple(max(1, round(s * frame_rate_hz)) for s in LAGS_S)


class Lags:
    """``[X, X - X[t - l] for l in lags]`` over frames pushed in blocks (frames before the first
    count as the first, as the backward differences of the features do). Any split of a log's
    frames gives the one-push rows bit for bit: the last ``max(lags)`` rows are carried."""

    def __init__(self, lags: tuple[int, ...]) -> None:
        self.lags = lags
        self.hist: np.ndarray | None = None  # the last max(lags) rows pushed (fewer at the start)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        if not self.lags or not len(X):
            return X
        ext = X if self.hist is None else np.concatenate([self.hist, X])
        h = len(ext) - len(X)
        i = np.arange(h, len(ext))
        out = [X] + [X - ext[np.maximum(i - lag, 0)] for lag in self.lags]
        self.hist = ext[-max(self.lags):]
        return np.concatenate(out, axis=1)


class BoostedTrees:
    """A fitted multi-class gradient-boosting classifier as node arrays.

    Attributes:
        classes: int64[K] label ids, the columns of :meth:`log_proba`.
        init: float[K] the raw score every row starts from (log class prior).
        learning_rate: the shrinkage of every tree's value.
        left, right, feature: int64[N] node arrays of all trees (children as absolute node indices,
            -1 at a leaf); threshold, value: float64[N].
        roots: int64[n_stages, K] node index of each tree's root.
        log_prior: float[K] log of each class's share of the training frames.
    """

    def __init__(self, classes: np.ndarray, init: np.ndarray, learning_rate: float, left: np.ndarray,
                 right: np.ndarray, feature: np.ndarray, threshold: np.ndarray, value: np.ndarray,
                 roots: np.ndarray, log_prior: np.ndarray, n_features: int) -> None:
        self.classes, self.init, self.learning_rate = classes, init, learning_rate
        self.left, self.right, self.feature, self.threshold, self.value = left, right, feature, threshold, value
        self.roots, self.log_prior, self.n_features = roots, log_prior, n_features
        # the walk's own layout: a leaf points at itself and lets every row pass (+inf), so each
        # level is one step for every tree, without asking which nodes are leaves
        leaf = left < 0
        self._next = np.stack([np.where(leaf, np.arange(len(left)), left), np.where(leaf, np.arange(len(left)), right)], axis=1)
        self._feature = np.where(leaf, 0, feature)
        self._threshold = np.where(leaf, np.inf, threshold)
        self._depth = 0  # the deepest tree's depth (children come after their parent: this ends)
        frontier = roots.reshape(-1)
        while len(frontier := frontier[~leaf[frontier]]):
            frontier = np.concatenate([left[frontier], right[frontier]])
            self._depth += 1

    @classmethod
    def fit(cls, X: np.ndarray, y: np.ndarray) -> BoostedTrees:
        """Fit on frames ``X`` float[m, d] with label ids ``y`` int64[m] (at least two labels): every
        :data:`TRAIN_STEP`-th frame, or every frame if that would miss a label."""
        from sklearn.ensemble import GradientBoostingClassifier

        classes = np.unique(y)
        if np.array_equal(np.unique(y[::TRAIN_STEP]), classes):
            X, y = X[::TRAIN_STEP], y[::TRAIN_STEP]
        if len(classes) < 2:
            raise ModelError(f"boosted emissions need at least two labels in the demonstrations, got {classes.tolist()}")
        clf = GradientBoostingClassifier(n_estimators=N_STAGES, max_depth=MAX_DEPTH, learning_rate=LEARNING_RATE,
                                         subsample=SUBSAMPLE, max_features="sqrt",
                                         min_samples_leaf=MIN_SAMPLES_LEAF, random_state=RANDOM_STATE)
        clf.fit(X, y)
        est = clf.estimators_  # [n_stages, K] regression trees (K = 1 for two classes)
        lefts, rights, feats, thrs, vals, roots = [], [], [], [], [], np.zeros(est.shape, np.int64)
        off = 0
        for i in range(est.shape[0]):
            for k in range(est.shape[1]):
                tr = est[i, k].tree_
                inner = tr.children_left >= 0
                lefts.append(np.where(inner, tr.children_left + off, -1))
                rights.append(np.where(inner, tr.children_right + off, -1))
                feats.append(np.where(inner, tr.feature, 0))
                thrs.append(np.where(inner, tr.threshold, 0.0))
                vals.append(tr.value[:, 0, 0])
                roots[i, k] = off
                off += tr.node_count
        init = _init_raw(clf, X[:1])
        prior = np.array([np.mean(y == c) for c in classes])
        return cls(classes.astype(np.int64), init, float(clf.learning_rate), np.concatenate(lefts),
                   np.concatenate(rights), np.concatenate(feats), np.concatenate(thrs), np.concatenate(vals),
                   roots, np.log(prior), X.shape[1])

    def raw(self, X: np.ndarray) -> np.ndarray:
        """Raw scores float[m, K'] (K' = K, or 1 for two classes): the init plus every tree's value
        (rows in blocks of :data:`ROWS`, which bounds the memory of walking every tree at once
        and keeps it in the cache; every row is walked alone, so the blocks do not change a bit)."""
        if len(X) > ROWS:
            return np.concatenate([self.raw(X[i:i + ROWS]) for i in range(0, len(X), ROWS)])
        m = len(X)
        X = np.asarray(X, np.float32)  # what sklearn's trees compare with their thresholds
        roots = self.roots.reshape(-1)
        nxt = self._next.ravel()
        node = roots
        if self._depth:  # the roots' level: one feature column and threshold per tree, for every row
            node = nxt[2 * roots + ~(X[:, self._feature[roots]] <= self._threshold[roots])]
        flat, base = X.ravel(), np.arange(m)[:, None] * X.shape[1]
        for _ in range(self._depth - 1):  # a level per pass
            right = ~(flat[base + self._feature[node]] <= self._threshold[node])
            node = nxt[2 * node + right]
        node = np.broadcast_to(node, (m, roots.size))  # trees that are a single leaf
        v = self.value[node].reshape(m, *self.roots.shape).sum(axis=1)
        return self.init + self.learning_rate * v

    def log_proba(self, X: np.ndarray) -> np.ndarray:
        """log p(class | x) float[m, K] of rows ``X`` float[m, n_features]."""
        r = self.raw(X)
        if r.shape[1] == 1:  # two classes: one logit for the second
            r = np.concatenate([np.zeros_like(r), r], axis=1)
        r = r - r.max(axis=1, keepdims=True)
        return r - np.log(np.exp(r).sum(axis=1, keepdims=True))

    # -- the model file -------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        """The trees as JSON: the node arrays packed (int64 ``left``, ``right``, ``feature``; float64
        ``threshold``, ``value``), the rest as lists of numbers."""
        return {"classes": self.classes.tolist(), "init": self.init.tolist(), "learning_rate": self.learning_rate,
                "n_features": self.n_features, "roots": self.roots.tolist(),
                **{k: pack_array(getattr(self, k), "<i8") for k in NODE_INTS},
                **{k: pack_array(getattr(self, k), "<f8") for k in NODE_FLOATS},
                "log_prior": self.log_prior.tolist()}

    @classmethod
    def from_json(cls, doc: Any, where: str = "boost_") -> BoostedTrees:
        """Read (packed node arrays, or the lists of numbers of model format 5 and earlier) and
        check node arrays of one length, children after their parent and inside the
        arrays, features inside the feature vector, finite numbers, one root per stage and class."""
        try:
            n_feat = int(doc["n_features"])
            ints = {k: unpack_array(doc[k], "<i8", f"{where}.{k}") for k in NODE_INTS}
            flts = {k: unpack_array(doc[k], "<f8", f"{where}.{k}") for k in NODE_FLOATS}
            classes = np.asarray(doc["classes"], np.int64)
            init = np.asarray(doc["init"], float)
            roots = np.asarray(doc["roots"], np.int64)
            log_prior = np.asarray(doc["log_prior"], float)
            lr = float(doc["learning_rate"])
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"{where}: expected boosted trees (classes, init, learning_rate, n_features, roots, "
                             f"left, right, feature, threshold, value, log_prior): {err}") from None
        n = len(ints["left"])
        k_raw = 1 if len(classes) == 2 else len(classes)
        ok = (n > 0 and all(a.ndim == 1 and len(a) == n for a in (*ints.values(), *flts.values()))
              and len(classes) >= 2 and init.shape == (k_raw,) and log_prior.shape == classes.shape
              and roots.ndim == 2 and roots.shape[1] == k_raw and ((roots >= 0) & (roots < n)).all()
              and np.isfinite(flts["threshold"]).all() and np.isfinite(flts["value"]).all()
              and np.isfinite(init).all() and np.isfinite(lr)
              and node_links_ok(ints["left"], ints["right"], ints["feature"], n_feat))
        if not ok:
            raise ModelError(f"{where}: malformed boosted trees (node arrays of one length, children after their "
                             f"parent and inside the arrays, features < {n_feat}, finite numbers, roots "
                             f"[stages, {k_raw}] inside the arrays)")
        return cls(classes, init, lr, ints["left"], ints["right"], ints["feature"], flts["threshold"],
                   flts["value"], roots, log_prior, n_feat)


def node_links_ok(left: np.ndarray, right: np.ndarray, feature: np.ndarray, n_features: int) -> bool:
    """Node arrays of one or many trees (children as node indices, -1 at a leaf; arrays of one
    length): every inner node's children come after it and inside the arrays, so a walk from any
    root ends, and its feature indexes the feature vector."""
    nodes = np.arange(len(left))
    inner = left >= 0
    return bool((left[inner] > nodes[inner]).all() and (right[inner] > nodes[inner]).all()
                and (left[inner] < len(left)).all() and (right[inner] < len(left)).all()
                and ((feature[inner] >= 0) & (feature[inner] < n_features)).all())


def _init_raw(clf: Any, X: np.ndarray) -> np.ndarray:
    """The raw score sklearn starts every row from: ``decision_function`` minus the trees' sum."""
    total = np.zeros((len(X), clf.estimators_.shape[1]))
    for i in range(clf.estimators_.shape[0]):
        for k in range(clf.estimators_.shape[1]):
            total[:, k] += clf.estimators_[i, k].predict(X)
    dec = clf.decision_function(X).reshape(len(X), -1)
    return (dec - clf.learning_rate * total)[0]


__all__ = ["LAGS_S", "BoostedTrees", "Lags", "lag_frames", "node_links_ok"]
