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

from ..errors import ModelError, NotFittedError
from ..log import Kinematics
from .features import UNLABELLED, Track

FORMAT = 1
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


class SubtaskConstraints:
    """Per-subtask, per-parameter statistics of fault-free demonstrations.

    Args:
        parameters: names of monitored parameters (keys of :data:`PARAMETERS`).
        arms: arms to monitor.
        sd_floor_frac: the sd used for margins is at least this fraction of the parameter's whole
            range over the task (all subtasks), so a subtask in which demonstrations hold a value
            perfectly still (the closed grasper) gets a tolerance of the order of the sensor's
            quantisation and the source's rounding instead of zero width (0.002 = 0.2 % of range).

    Learned state: ``subtasks_`` (label ids), ``names_``, ``stats_`` (list of
    ``{"arm", "parameter", "unit", "stats": {subtask id: {"min", "max", "mean", "sd", "n"}}}``).
    """

    _state: ClassVar[tuple[str, ...]] = ("subtasks_", "names_", "stats_")

    def __init__(self, parameters: tuple[str, ...] | list[str] = DEFAULT_PARAMETERS,
                 arms: tuple[str, ...] | list[str] = ("left", "right"),
                 sd_floor_frac: float = 0.002) -> None:
        self.parameters = parameters
        self.arms = arms
        self.sd_floor_frac = sd_floor_frac

    def get_params(self) -> dict[str, Any]:
        return {"parameters": list(self.parameters), "arms": list(self.arms),
                "sd_floor_frac": self.sd_floor_frac}

    def fit(self, tracks: list[Track], labels: list[np.ndarray]) -> SubtaskConstraints:
        """Statistics per subtask over every sample of ``tracks`` labelled with it."""
        if not tracks:
            raise ModelError("no training logs")
        ys = np.concatenate([np.asarray(y) for y in labels])
        subtasks = [int(s) for s in np.unique(ys) if s != UNLABELLED]
        names: dict[int, str] = {}
        for t in tracks:
            names.update(t.label_names)
        stats = []
        shared: dict[tuple[int, str], Any] = {}
        for arm in self.arms:
            for p in self.parameters:
                vals = [parameter_values(t, arm, p, shared) for t in tracks]
                if any(v is None for v in vals):
                    continue
                v_all = np.concatenate(vals)  # type: ignore[arg-type]
                fin = v_all[np.isfinite(v_all)]
                floor = float(self.sd_floor_frac * (fin.max() - fin.min())) if len(fin) else 0.0
                per: dict[str, dict[str, float]] = {}
                for s in subtasks:
                    x = v_all[ys == s]
                    x = x[np.isfinite(x)]
                    if len(x) == 0:
                        continue
                    # per-demonstration extremes: their spread is how far a new demonstration's
                    # extreme may plausibly lie beyond the pooled one
                    ext = [(float(v[m].min()), float(v[m].max())) for v, y in zip(vals, labels, strict=True)
                           if (m := (np.asarray(y) == s) & np.isfinite(v)).any()]  # type: ignore[arg-type]
                    mins, maxs = np.array([e[0] for e in ext]), np.array([e[1] for e in ext])
                    sd = float(x.std())
                    edge = _edge_stats(vals, labels, tracks, s)  # type: ignore[arg-type]
                    whole = np.array([x.min(), x.max(), sd])
                    edge = np.where(np.isfinite(edge), edge, whole)  # windows no demonstration reaches
                    per[str(s)] = {"min": float(x.min()), "max": float(x.max()), "mean": float(x.mean()),
                                   "sd": sd, "n": len(x), "demos": len(ext),
                                   "sd_min": float(mins.std()) if len(ext) > 1 else 0.0,
                                   "sd_max": float(maxs.std()) if len(ext) > 1 else 0.0,
                                   "sd_floor": floor,
                                   # [[min, max, sd] per EDGE_WINDOWS_S] of the subtask's first / last w s
                                   "head": edge[0].round(9).tolist(), "tail": edge[1].round(9).tolist()}
                stats.append({"arm": arm, "parameter": p, "unit": PARAMETERS[p][0], "stats": per})
        if not stats:
            raise ModelError(f"none of the monitored parameters {list(self.parameters)} is present on "
                             f"arms {list(self.arms)}")
        self.subtasks_ = subtasks
        self.names_ = {s: names.get(s, str(s)) for s in subtasks}
        self.stats_ = stats
        self.__dict__.pop("_edge_arrays", None)  # edge tables of an earlier fit
        return self

    def _check(self) -> None:
        if not all(hasattr(self, k) for k in self._state):
            raise NotFittedError("SubtaskConstraints is not fitted")

    def bounds(self, margin_sd: float | dict[str, float]) -> list[dict[str, Any]]:
        """Per (arm, parameter): ``{subtask id: (lower, upper)}`` with ``k = margin_sd``.

        ``margin_sd`` is one k for every parameter, or a map ``"arm.parameter" -> k`` (as
        calibrated per parameter by ``ctxlog learn``; missing keys use the largest k given).
        """
        self._check()
        out = []
        for e in self.stats_:
            k = margin_for(margin_sd, e["arm"], e["parameter"])
            b = {s: (st["min"] - k * max(st["sd"], st.get("sd_min", 0.0), st.get("sd_floor", 0.0)),
                     st["max"] + k * max(st["sd"], st.get("sd_max", 0.0), st.get("sd_floor", 0.0)))
                 for s, st in e["stats"].items()}
            out.append({"arm": e["arm"], "parameter": e["parameter"], "unit": e["unit"], "margin_sd": k,
                        "bounds": b})
        return out

    def edge_tables(self, margin_sd: float | dict[str, float], side: str, keys: np.ndarray
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per (arm, parameter), in the order of :meth:`bounds`: (lower, upper), each
        float[len(EDGE_WINDOWS_S) + 1, len(keys)]. Row i is the envelope of the subtask's first
        (``side="head"``) or last (``"tail"``) ``EDGE_WINDOWS_S[i]`` seconds,
        ``[min - k sd_e, max + k sd_e]`` with ``sd_e`` the sd of the samples in that edge (at
        least ``sd_floor``); the last row, and a window without edge statistics, is the whole
        subtask (:meth:`bounds`). NaN for subtasks in ``keys`` without statistics. The
        margin-free edge statistics are gathered into arrays once per side and keys."""
        self._check()
        cache = self.__dict__.setdefault("_edge_arrays", {})
        ck = (side, tuple(int(x) for x in keys))
        if ck not in cache:
            nw, npar = len(EDGE_WINDOWS_S), len(self.stats_)
            elo, ehi, esd = (np.full((npar, nw, len(keys)), np.nan) for _ in range(3))
            for pi, e in enumerate(self.stats_):
                for j, sub in enumerate(keys):
                    st = e["stats"].get(str(int(sub)))
                    edge = None if st is None else st.get(side)
                    if edge is None or len(edge) != nw:
                        continue
                    for i, r in enumerate(edge):
                        r = np.asarray(r, float)
                        if r.size >= 2 and np.all(np.isfinite(r)):
                            # the edge's own spread: the whole subtask's sd (the grasper closing
                            # during "Grabbing") would widen a closed-jaw tail by the whole motion
                            elo[pi, i, j], ehi[pi, i, j] = r[0], r[1]
                            esd[pi, i, j] = max(r[2] if r.size > 2 else st["sd"], st.get("sd_floor", 0.0))
            cache[ck] = (elo, ehi, esd)
        elo, ehi, esd = cache[ck]
        k = np.array([margin_for(margin_sd, e["arm"], e["parameter"]) for e in self.stats_])[:, None, None]
        whole = np.full((len(self.stats_), 2, len(keys)), np.nan)
        for pi, b in enumerate(self.bounds(margin_sd)):
            for j, sub in enumerate(keys):
                if str(int(sub)) in b["bounds"]:
                    whole[pi, :, j] = b["bounds"][str(int(sub))]
        ok = np.isfinite(elo)
        lo = np.concatenate([np.where(ok, elo - k * esd, whole[:, :1]), whole[:, :1]], axis=1)
        hi = np.concatenate([np.where(ok, ehi + k * esd, whole[:, 1:]), whole[:, 1:]], axis=1)
        return [(lo[i], hi[i]) for i in range(len(self.stats_))]

    def bounds_doc(self, margin_sd: float | dict[str, float]) -> dict[str, Any]:
        """The ``ctxlog.bounds.json`` attachment (docs/log-format.md). With per-parameter
        margins the top-level ``margin_sd`` is the largest one and ``margin_mode`` says so."""
        per = isinstance(margin_sd, dict)
        top = max(margin_sd.values()) if per and margin_sd else margin_sd
        return {"margin_sd": float(top),  # type: ignore[arg-type]
                "margin_mode": "calibrated per parameter" if per else "uniform",
                "subtasks": {str(s): n for s, n in self.names_.items()},
                "parameters": [{**b, "bounds": {s: [lo, hi] for s, (lo, hi) in b["bounds"].items()}}
                               for b in self.bounds(margin_sd)]}

    def to_json(self) -> dict[str, Any]:
        self._check()
        return {"format": FORMAT, "kind": type(self).__name__, "params": self.get_params(),
                "state": {"subtasks_": self.subtasks_, "names_": {str(k): v for k, v in self.names_.items()},
                          "stats_": self.stats_}}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> SubtaskConstraints:
        if doc.get("kind") != cls.__name__ or doc.get("format") != FORMAT:
            raise ModelError(f"expected {cls.__name__} v{FORMAT}, got {doc.get('kind')!r} v{doc.get('format')!r}")
        c = cls(**doc.get("params", {}))
        st = doc.get("state", {})
        try:
            c.subtasks_ = [int(s) for s in st["subtasks_"]]
            c.names_ = {int(k): v for k, v in st["names_"].items()}
            c.stats_ = list(st["stats_"])
        except (KeyError, TypeError, ValueError) as err:
            raise ModelError(f"constraints state malformed: {err}") from err
        return c


__all__ = ["DEFAULT_PARAMETERS", "EDGE_WINDOWS_S", "PARAMETERS", "SubtaskConstraints", "margin_for", "parameter_values", "register_parameter"]
