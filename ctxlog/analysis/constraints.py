"""Per-subtask safety constraints: min, max, mean and sd of each monitored kinematic parameter.

For subtask ``s`` and parameter ``p`` (per arm) the envelope applied with a margin of ``k`` sd is
``[min - k sd_lo, max + k sd_hi]``: both bounds move outward (unlike the study, whose lower bound
was scaled by the same factor as the upper one). ``sd_lo = max(sd, sd_min)`` and
``sd_hi = max(sd, sd_max)`` (both at least ``sd_floor``, 0.2 % of the parameter's range), where ``sd`` is the pooled sample sd of the subtask's samples and
``sd_min`` / ``sd_max`` the sd over demonstrations of their own minimum / maximum in the subtask:
a parameter that is nearly constant within each demonstration but differs between them (an idle
arm's grasper) gets a margin scaled by how much demonstrations differ, not by its tiny sample sd.
The study compared k = 0 and k = 1; any k >= 0 can be chosen at monitoring time.

Monitored parameters are pluggable: :data:`PARAMETERS` maps a name to (unit, extractor), the
extractor taking a :class:`~ctxlog.log.Kinematics` and returning float64[n] or None when the
arm lacks the field. Defaults: Cartesian ``x``, ``y``, ``z`` (m) and ``grasper`` (rad).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator

from ..errors import ModelError
from ..log import Kinematics
from .estimator import check_fitted
from .features import UNLABELLED, Track

FORMAT = 2  # 1: stats_ as a list of dicts per feature and subtask (read and migrated)
# Lengths (s) of the head / tail of a subtask whose own envelopes are learned: near a predicted
# boundary a -> b the samples the segmenter may have mislabelled are the *end* of a or the *start*
# of b, so only that part's envelope is borrowed (see ctxlog.analysis.violations).
EDGE_WINDOWS_S = (0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


def _edge_stats(vals: list[np.ndarray], labels: list[np.ndarray], tracks: list[Track], s: int) -> np.ndarray:
    """[2, len(EDGE_WINDOWS_S), 3]: (min, max, sd) of the samples in the first (row 0) / last
    (row 1) ``w`` s of every run of label ``s`` over the demonstrations, per window ``w`` of
    :data:`EDGE_WINDOWS_S` (NaN where no finite sample)."""
    from .features import runs

    W = len(EDGE_WINDOWS_S)
    pools: list[list[list[np.ndarray]]] = [[[] for _ in range(W)] for _ in range(2)]
    for v, y, t in zip(vals, labels, tracks, strict=True):
        st, en, lab = runs(np.asarray(y))
        for a, b in zip(st[lab == s], en[lab == s], strict=True):
            x, tt = v[a:b], t.t_ns[a:b]
            fin = np.isfinite(x)
            for i, w in enumerate(EDGE_WINDOWS_S):
                pools[0][i].append(x[(tt < tt[0] + w * 1e9) & fin])
                pools[1][i].append(x[(tt > tt[-1] - w * 1e9) & fin])
    out = np.full((2, W, 3), np.nan)
    for j in range(2):
        for i in range(W):
            x = np.concatenate(pools[j][i]) if pools[j][i] else np.zeros(0)
            if len(x):
                out[j, i] = (x.min(), x.max(), x.std())
    return out


def _pos(i: int) -> Callable[[Kinematics], np.ndarray | None]:
    return lambda k: None if k.position is None else k.position[:, i]


def _joint(i: int) -> Callable[[Kinematics], np.ndarray | None]:
    return lambda k: None if k.joint_positions is None or k.joint_positions.shape[1] <= i \
        else k.joint_positions[:, i]


SPEED_WINDOW_S = 0.01


def backward_rate(t_ns: np.ndarray, values: np.ndarray, window_s: float = SPEED_WINDOW_S) -> np.ndarray:
    """Causal rate of change of ``values`` (float[n] or float[n, d]) per second: at sample i,
    (x[i] - x[i - w]) / (t[i] - t[i - w]) with w the samples in ``window_s`` (at least 1); the
    first w samples repeat sample w. A window of a few samples keeps the sensor's quantisation
    out of it while a sudden jump shows within the window."""
    values = np.asarray(values, float)
    n = len(t_ns)
    dt = float(np.median(np.diff(t_ns))) / 1e9 if n > 1 else 0.0
    w = max(1, round(window_s / dt)) if dt > 0 else 1
    j = np.maximum(np.arange(n) - w, 0)
    span = (t_ns - t_ns[j]) / 1e9
    if values.ndim == 2:
        span = span[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(span > 0, (values - values[j]) / np.where(span > 0, span, 1.0), 0.0)
    if n > w:
        r[:w] = r[w]
    return r


def tool_velocity(k: Kinematics, window_s: float = SPEED_WINDOW_S) -> np.ndarray | None:
    """Cartesian tool velocity (m/s, float[n, 3]), :func:`backward_rate` of the position."""
    if k.position is None or len(k.t_ns) < 2:
        return None
    return backward_rate(k.t_ns, k.position, window_s)


# Parameters derived from the tool velocity: their extractors below, and one velocity per arm
# serves them all in a pass (see parameter_values' cache)
_FROM_VELOCITY: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "vx": lambda v: v[:, 0], "vy": lambda v: v[:, 1], "vz": lambda v: v[:, 2],
    "speed": lambda v: np.linalg.norm(v, axis=1),
}


def _from_velocity(name: str) -> Callable[[Kinematics], np.ndarray | None]:
    derive = _FROM_VELOCITY[name]

    def f(k: Kinematics) -> np.ndarray | None:
        v = tool_velocity(k)
        return None if v is None else derive(v)
    return f


def tool_speed(k: Kinematics) -> np.ndarray | None:
    """|velocity| (m/s) of :func:`tool_velocity`."""
    return _from_velocity("speed")(k)


def grasper_rate(k: Kinematics, window_s: float = SPEED_WINDOW_S) -> np.ndarray | None:
    """Grasper opening rate (rad/s, > 0 opening), :func:`backward_rate` of the grasper angle."""
    if k.grasper_angle is None or len(k.t_ns) < 2:
        return None
    return backward_rate(k.t_ns, k.grasper_angle, window_s)


PARAMETERS: dict[str, tuple[str, Callable[[Kinematics], np.ndarray | None]]] = {
    "x": ("m", _pos(0)),
    "y": ("m", _pos(1)),
    "z": ("m", _pos(2)),
    "grasper": ("rad", lambda k: k.grasper_angle),
    "speed": ("m/s", tool_speed),
    "grasper_rate": ("rad/s", grasper_rate),
    "vx": ("m/s", _from_velocity("vx")),
    "vy": ("m/s", _from_velocity("vy")),
    "vz": ("m/s", _from_velocity("vz")),
    **{f"j{i}": ("rad", _joint(i)) for i in range(8)},
}
DEFAULT_PARAMETERS = ("x", "y", "z", "grasper")
_BUILTIN = dict((k, f) for k, (_, f) in PARAMETERS.items())  # a re-registered name loses the shared velocity


def register_parameter(name: str, unit: str, extractor: Callable[[Kinematics], np.ndarray | None]) -> None:
    """Make a new monitored parameter available (e.g. a speed, a force component)."""
    PARAMETERS[name] = (unit, extractor)


def parameter_values(track: Track, arm: str, parameter: str,
                     cache: dict[tuple[int, str], Any] | None = None) -> np.ndarray | None:
    """Per-sample values of ``parameter`` on ``arm`` (units in ``PARAMETERS``), None when the arm
    or its field is missing. ``cache`` (a dict the caller keeps for one pass over a track) holds
    what several parameters share: vx, vy, vz and speed use one velocity per arm and track."""
    if parameter not in PARAMETERS:
        raise ModelError(f"unknown monitored parameter {parameter!r}; known: {sorted(PARAMETERS)}")
    kin = track.arms.get(arm)
    if kin is None:
        return None
    derive = _FROM_VELOCITY.get(parameter)
    if cache is None or derive is None or PARAMETERS[parameter][1] is not _BUILTIN[parameter]:
        return PARAMETERS[parameter][1](kin)
    key = (id(track), f"{arm}.velocity")
    if key not in cache:
        cache[key] = tool_velocity(kin)
    v = cache[key]
    return None if v is None else derive(v)


def margin_for(margin_sd: float | dict[str, float], arm: str, parameter: str) -> float:
    """The k applying to ``arm.parameter``."""
    if isinstance(margin_sd, dict):
        k = margin_sd.get(f"{arm}.{parameter}", max(margin_sd.values()) if margin_sd else 0.0)
    else:
        k = margin_sd
    k = float(k)
    if not np.isfinite(k) or k < 0:
        raise ModelError(f"margin for {arm} {parameter} must be a finite number >= 0 sd, got {k}")
    return k


# Columns of SubtaskConstraints.stats_ (units: the parameter's, except n and demos, counts)
STATS = ("min", "max", "mean", "sd", "n", "demos", "sd_min", "sd_max", "sd_floor")
MIN, MAX, MEAN, SD, N, DEMOS, SD_MIN, SD_MAX, SD_FLOOR = range(len(STATS))
EDGE_SIDES = ("head", "tail")


class SubtaskConstraints(BaseEstimator):
    """Per-subtask, per-parameter statistics of fault-free demonstrations.

    Args:
        parameters: names of monitored parameters (keys of :data:`PARAMETERS`).
        arms: arms to monitor.
        sd_floor_frac: the sd used for margins is at least this fraction of the parameter's whole
            range over the task (all subtasks), so a subtask in which demonstrations hold a value
            perfectly still (the closed grasper) gets a tolerance of the order of the sensor's
            quantisation and the source's rounding instead of zero width (0.002 = 0.2 % of range).

    Learned state (arrays; S subtasks, F monitored ``arm.parameter`` features, W edge windows):

    - ``subtasks_`` int64[S] (sorted label ids) and ``subtask_names_`` str[S];
    - ``arms_``, ``parameters_``, ``units_`` str[F]: feature f is ``arms_[f].parameters_[f]``
      in ``units_[f]`` (features absent from a training log are left out);
    - ``stats_`` float[S, F, len(STATS)]: per subtask and feature the columns of :data:`STATS`
      (min, max, mean, sd in the parameter's unit; n samples; demos with samples; sd over the
      demonstrations of their own min / max; the sd floor), NaN rows where the subtask has no
      finite sample of the feature;
    - ``edges_`` float[S, F, 2, W, 3]: (min, max, sd) of the subtask's first (``[..., 0, ...]``)
      / last (``[..., 1, ...]``) ``EDGE_WINDOWS_S[w]`` seconds over the demonstrations.

    JSON (nested lists, ``null`` for NaN) only at the file boundary: :meth:`to_json` /
    :meth:`from_json`, which also reads the format-1 layout (dicts per feature and subtask).
    """

    _state: ClassVar[tuple[str, ...]] = ("subtasks_", "subtask_names_", "arms_", "parameters_", "units_",
                                         "stats_", "edges_")

    def __init__(self, parameters: tuple[str, ...] | list[str] = DEFAULT_PARAMETERS,
                 arms: tuple[str, ...] | list[str] = ("left", "right"),
                 sd_floor_frac: float = 0.002) -> None:
        self.parameters = parameters
        self.arms = arms
        self.sd_floor_frac = sd_floor_frac

    def fit(self, tracks: list[Track], labels: list[np.ndarray]) -> SubtaskConstraints:
        """Statistics per subtask over every sample of ``tracks`` labelled with it."""
        if not tracks:
            raise ModelError("no training logs")
        ys = np.concatenate([np.asarray(y) for y in labels])
        subtasks = np.array([int(s) for s in np.unique(ys) if s != UNLABELLED], np.int64)
        names: dict[int, str] = {}
        for t in tracks:
            names.update(t.label_names)
        feats: list[tuple[str, str]] = []
        stats: list[np.ndarray] = []  # per feature: [S, len(STATS)]
        edges: list[np.ndarray] = []  # per feature: [S, 2, W, 3]
        shared: dict[tuple[int, str], Any] = {}
        W = len(EDGE_WINDOWS_S)
        for arm in self.arms:
            for p in self.parameters:
                got = [parameter_values(t, arm, p, shared) for t in tracks]
                vals = [v for v in got if v is not None]
                if len(vals) < len(got):  # some log lacks the signal: no bound on it
                    continue
                v_all = np.concatenate(vals)
                fin = v_all[np.isfinite(v_all)]
                floor = float(self.sd_floor_frac * (fin.max() - fin.min())) if len(fin) else 0.0
                st = np.full((len(subtasks), len(STATS)), np.nan)
                ed = np.full((len(subtasks), 2, W, 3), np.nan)
                for i, s in enumerate(subtasks.tolist()):
                    x = v_all[ys == s]
                    x = x[np.isfinite(x)]
                    if len(x) == 0:
                        continue
                    # per-demonstration extremes: their spread is how far a new demonstration's
                    # extreme may plausibly lie beyond the pooled one
                    ext = [(float(v[m].min()), float(v[m].max())) for v, y in zip(vals, labels, strict=True)
                           if (m := (np.asarray(y) == s) & np.isfinite(v)).any()]
                    mins, maxs = np.array([e[0] for e in ext]), np.array([e[1] for e in ext])
                    sd = float(x.std())
                    edge = _edge_stats(vals, labels, tracks, s)
                    whole = np.array([x.min(), x.max(), sd])
                    edge = np.where(np.isfinite(edge), edge, whole)  # windows no demonstration reaches
                    st[i] = (x.min(), x.max(), x.mean(), sd, len(x), len(ext),
                             float(mins.std()) if len(ext) > 1 else 0.0,
                             float(maxs.std()) if len(ext) > 1 else 0.0, floor)
                    ed[i] = edge.round(9)
                feats.append((arm, p))
                stats.append(st)
                edges.append(ed)
        if not feats:
            raise ModelError(f"none of the monitored parameters {list(self.parameters)} is present on "
                             f"arms {list(self.arms)}")
        self.subtasks_ = subtasks
        self.subtask_names_ = np.array([names.get(int(s), str(s)) for s in subtasks], dtype=object)
        self.arms_ = np.array([a for a, _ in feats], dtype=object)
        self.parameters_ = np.array([p for _, p in feats], dtype=object)
        self.units_ = np.array([PARAMETERS[p][0] for _, p in feats], dtype=object)
        self.stats_ = np.stack(stats, axis=1)
        self.edges_ = np.stack(edges, axis=1)
        return self

    # -- views of the learned state --------------------------------------------------------

    @property
    def names_(self) -> dict[int, str]:
        """Subtask id -> name (a view of ``subtasks_`` / ``subtask_names_``)."""
        check_fitted(self)
        return {int(s): str(n) for s, n in zip(self.subtasks_, self.subtask_names_, strict=True)}

    def subtask_name(self, subtask_id: int) -> str:
        """The name of subtask ``subtask_id``, ``str(subtask_id)`` for one not learned."""
        r = int(self.rows(np.array([subtask_id], np.int64))[0])
        return str(self.subtask_names_[r]) if r >= 0 else str(subtask_id)

    @property
    def keys(self) -> list[str]:
        """``"arm.parameter"`` of each feature (column f of :attr:`stats_`)."""
        check_fitted(self)
        return [f"{a}.{p}" for a, p in zip(self.arms_, self.parameters_, strict=True)]

    def rows(self, subtask_ids: np.ndarray) -> np.ndarray:
        """Row of each id in :attr:`subtasks_` (int64, -1 where the subtask was not learned)."""
        check_fitted(self)
        ids = np.asarray(subtask_ids, np.int64)
        if not len(self.subtasks_):
            return np.full(ids.shape, -1, np.int64)
        j = np.clip(np.searchsorted(self.subtasks_, ids), 0, len(self.subtasks_) - 1)
        return np.where(self.subtasks_[j] == ids, j, -1)

    def margins(self, margin_sd: float | dict[str, float]) -> np.ndarray:
        """float[F]: the k (sd) applying to each feature (:func:`margin_for`)."""
        check_fitted(self)
        return np.array([margin_for(margin_sd, a, p) for a, p in zip(self.arms_, self.parameters_, strict=True)])

    def entries(self, margin_sd: float | dict[str, float]) -> list[dict[str, Any]]:
        """Per feature: ``{"arm", "parameter", "unit", "margin_sd"}`` (the k applied)."""
        k = self.margins(margin_sd)
        return [{"arm": str(a), "parameter": str(p), "unit": str(u), "margin_sd": float(kk)}
                for a, p, u, kk in zip(self.arms_, self.parameters_, self.units_, k, strict=True)]

    # -- envelopes ---------------------------------------------------------------------------

    def bounds(self, margin_sd: float | dict[str, float]) -> np.ndarray:
        """float[S, F, 2]: (lower, upper) of subtask ``subtasks_[s]`` and feature f with
        ``k = margin_sd``: ``[min - k sd_lo, max + k sd_hi]`` (see the module docstring), NaN
        where the subtask has no statistics for the feature.

        ``margin_sd`` is one k for every parameter, or a map ``"arm.parameter" -> k`` (as
        calibrated per parameter by ``ctxlog learn``; missing keys use the largest k given).
        """
        k = self.margins(margin_sd)
        st = self.stats_
        sd_lo = np.maximum(np.maximum(st[..., SD], st[..., SD_MIN]), st[..., SD_FLOOR])
        sd_hi = np.maximum(np.maximum(st[..., SD], st[..., SD_MAX]), st[..., SD_FLOOR])
        with np.errstate(over="ignore", invalid="ignore"):
            B = np.stack([st[..., MIN] - k * sd_lo, st[..., MAX] + k * sd_hi], axis=-1)
        bad = np.isfinite(st[..., MIN]) & ~np.isfinite(B).all(axis=-1)
        if bad.any():  # statistics near the float range (a damaged file): no finite envelope
            i, f = np.argwhere(bad)[0]
            raise ModelError(f"constraints: the bounds of {self.keys[f]} in subtask {int(self.subtasks_[i])} "
                             f"overflow at {k[f]:g} sd (min {st[i, f, MIN]:g}, max {st[i, f, MAX]:g}, "
                             f"sd {st[i, f, SD]:g}): the model's statistics are out of range")
        return B

    def edge_tables(self, margin_sd: float | dict[str, float], side: str, keys: np.ndarray
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per feature, in the order of :meth:`bounds`: (lower, upper), each
        float[len(EDGE_WINDOWS_S) + 1, len(keys)]. Row i is the envelope of the subtask's first
        (``side="head"``) or last (``"tail"``) ``EDGE_WINDOWS_S[i]`` seconds,
        ``[min - k sd_e, max + k sd_e]`` with ``sd_e`` the sd of the samples in that edge (at
        least ``sd_floor``; the whole subtask's sd would widen a closed-jaw tail by the grasper's
        whole closing motion); the last row, and a window without edge statistics, is the whole
        subtask (:meth:`bounds`). NaN for subtasks in ``keys`` without statistics."""
        if side not in EDGE_SIDES:
            raise ValueError(f"side must be one of {EDGE_SIDES}, got {side!r}")
        rows = self.rows(keys)
        known = (rows >= 0)[:, None]
        r = np.where(rows >= 0, rows, 0)
        E = np.where(known[:, :, None, None], self.edges_[r, :, EDGE_SIDES.index(side)], np.nan)  # [K, F, W, 3]
        ok = np.isfinite(E).all(axis=-1)
        floor = np.where(known, self.stats_[r, :, SD_FLOOR], np.nan)[:, :, None]
        elo = np.where(ok, E[..., 0], np.nan)
        ehi = np.where(ok, E[..., 1], np.nan)
        esd = np.where(ok, np.maximum(E[..., 2], floor), np.nan)
        whole = np.where(known[:, :, None], self.bounds(margin_sd)[r], np.nan)  # [K, F, 2]
        k = self.margins(margin_sd)[None, :, None]
        w_lo, w_hi = whole[:, :, :1], whole[:, :, 1:]
        lo = np.concatenate([np.where(ok, elo - k * esd, w_lo), w_lo], axis=2)  # [K, F, W + 1]
        hi = np.concatenate([np.where(ok, ehi + k * esd, w_hi), w_hi], axis=2)
        lo, hi = lo.transpose(1, 2, 0), hi.transpose(1, 2, 0)
        return [(lo[f], hi[f]) for f in range(lo.shape[0])]

    def bounds_doc(self, margin_sd: float | dict[str, float]) -> dict[str, Any]:
        """The ``ctxlog.bounds.json`` attachment (docs/log-format.md). With per-parameter
        margins the top-level ``margin_sd`` is the largest one and ``margin_mode`` says so."""
        per = isinstance(margin_sd, dict)
        top = max(margin_sd.values()) if isinstance(margin_sd, dict) and margin_sd else margin_sd
        B = self.bounds(margin_sd)
        subs = [str(int(s)) for s in self.subtasks_]
        params = []
        for f, e in enumerate(self.entries(margin_sd)):
            fin = np.isfinite(B[:, f]).all(axis=1)
            params.append({**e, "bounds": {subs[i]: B[i, f].tolist() for i in np.flatnonzero(fin)}})
        return {"margin_sd": float(top),  # type: ignore[arg-type]
                "margin_mode": "calibrated per parameter" if per else "uniform",
                "subtasks": {str(s): n for s, n in self.names_.items()},
                "parameters": params}

    # -- the file boundary -------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        """The format-2 layout: the arrays as nested lists, ``null`` for NaN."""
        check_fitted(self)
        return {"format": FORMAT, "kind": type(self).__name__,
                "params": {"parameters": list(self.parameters), "arms": list(self.arms),
                           "sd_floor_frac": self.sd_floor_frac},
                "state": {"subtasks_": self.subtasks_.tolist(), "subtask_names_": self.subtask_names_.tolist(),
                          "arms_": self.arms_.tolist(), "parameters_": self.parameters_.tolist(),
                          "units_": self.units_.tolist(), "stat_columns": list(STATS),
                          "edge_windows_s": list(EDGE_WINDOWS_S),
                          "stats_": _nan_to_null(self.stats_), "edges_": _nan_to_null(self.edges_)}}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> SubtaskConstraints:
        """Read the format-2 layout, or migrate format 1 (see :func:`_state_from_format1`)."""
        fmt = doc.get("format")
        if doc.get("kind") != cls.__name__ or fmt not in (1, FORMAT):
            raise ModelError(f"expected {cls.__name__} v1 or v{FORMAT}, got {doc.get('kind')!r} v{fmt!r}")
        c = cls(**doc.get("params", {}))
        st = doc.get("state", {})
        try:
            state = _state_from_format1(st) if fmt == 1 else {
                "subtasks_": np.asarray(st["subtasks_"], np.int64).reshape(-1),
                "subtask_names_": np.array([str(x) for x in st["subtask_names_"]], dtype=object),
                **{k: np.array([str(x) for x in st[k]], dtype=object) for k in ("arms_", "parameters_", "units_")},
                "stats_": np.array(st["stats_"], dtype=float),
                "edges_": np.array(st["edges_"], dtype=float)}
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"constraints state malformed: {err}") from err
        S, F = len(state["subtasks_"]), len(state["arms_"])
        want = {"subtask_names_": (S,), "parameters_": (F,), "units_": (F,), "stats_": (S, F, len(STATS)),
                "edges_": (S, F, 2, len(EDGE_WINDOWS_S), 3)}
        for k, shape in want.items():
            if state[k].shape != shape:
                raise ModelError(f"constraints state malformed: {k} has shape {state[k].shape}, expected {shape}")
        if (np.diff(state["subtasks_"]) <= 0).any():
            raise ModelError("constraints state malformed: subtasks_ must be increasing subtask ids")
        for k, v in state.items():
            setattr(c, k, v)
        return c


def _nan_to_null(a: np.ndarray) -> list[Any]:
    """Nested lists of ``a`` with None (JSON null) for NaN."""
    if np.isfinite(a).all():
        return a.tolist()  # type: ignore[no-any-return]
    # numpy's stubs reject None as where's fill value, which gives a legal object array
    return np.where(np.isfinite(a), a, None).tolist()  # type: ignore[call-overload]


def _state_from_format1(st: dict[str, Any]) -> dict[str, np.ndarray]:
    """The learned arrays from a format-1 state (``stats_``: a list of ``{"arm", "parameter",
    "unit", "stats": {subtask id: {"min", "max", "mean", "sd", "n", ...}}}``). Keys that older
    files lack take the value the former code read for them: ``sd_min`` / ``sd_max`` /
    ``sd_floor`` 0, ``n`` / ``demos`` unknown (NaN); an edge table without W rows is no edge
    (the whole subtask applies) and an edge row of (min, max) takes the subtask's sd."""
    entries = list(st["stats_"])
    ids = {int(s) for s in st["subtasks_"]} | {int(s) for e in entries for s in e["stats"]}
    subtasks = np.array(sorted(ids), np.int64)
    names = {int(k): str(v) for k, v in st["names_"].items()}
    row = {int(s): i for i, s in enumerate(subtasks)}
    W = len(EDGE_WINDOWS_S)
    stats = np.full((len(subtasks), len(entries), len(STATS)), np.nan)
    edges = np.full((len(subtasks), len(entries), 2, W, 3), np.nan)
    for f, e in enumerate(entries):
        for s, x in e["stats"].items():
            i = row[int(s)]
            stats[i, f] = [float(x["min"]), float(x["max"]), float(x["mean"]), float(x["sd"]),
                           float(x.get("n", np.nan)), float(x.get("demos", np.nan)), float(x.get("sd_min", 0.0)),
                           float(x.get("sd_max", 0.0)), float(x.get("sd_floor", 0.0))]
            for j, side in enumerate(EDGE_SIDES):
                table = x.get(side)
                if table is None or len(table) != W:
                    continue
                for w, r in enumerate(table):
                    r = np.asarray(r, float)
                    if r.size >= 2 and np.isfinite(r).all():
                        edges[i, f, j, w] = (r[0], r[1], r[2] if r.size > 2 else float(x["sd"]))
    return {"subtasks_": subtasks,
            "subtask_names_": np.array([names.get(int(s), str(s)) for s in subtasks], dtype=object),
            "arms_": np.array([str(e["arm"]) for e in entries], dtype=object),
            "parameters_": np.array([str(e["parameter"]) for e in entries], dtype=object),
            "units_": np.array([str(e["unit"]) for e in entries], dtype=object),
            "stats_": stats, "edges_": edges}


__all__ = ["DEFAULT_PARAMETERS", "EDGE_SIDES", "EDGE_WINDOWS_S", "PARAMETERS", "STATS", "SubtaskConstraints",
           "margin_for", "parameter_values", "register_parameter"]
