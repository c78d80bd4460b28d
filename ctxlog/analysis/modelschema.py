"""The schema of a model file (``ctxlog learn``), checked before a model is used.

A model that loads but is wrong (empty constraint statistics, min > max, a negative sd, a string
where a list belongs, NaN bounds) would silently switch the monitor off or make it flag nothing,
so every model file is validated against :data:`SCHEMA_VERSION` of this schema first. The error
names the file and the offending key path, e.g. ``state.constraints.state.stats_[3].stats.2.sd``,
and what was expected there.

Schema version 7 covers model formats 1 to 7 (:data:`ctxlog.analysis.model.FORMAT`); 1 and 2
differ in the constraints' state: format 1 holds a list of objects per feature and subtask,
format 2 the learned arrays (``stats_`` [S, F, columns], ``edges_`` [S, F, 2, W, 3], ``null``
where a subtask has no statistics), checked as arrays. Format 3 adds the hmm segmenter's grasper
gate (``state.segmenter.state.gate_``: the grasper-free segmenter, checked as a segmenter, and its
grasper ranges ``lo`` / ``hi`` [arm, S], ``allowed`` [S, S]), ``null`` when there is none. Format 4
adds its boosted emissions (``state.segmenter.state.boost_``: an object of node arrays whose
classes are labels of ``states_``, checked further by :meth:`ctxlog.analysis.boosting.BoostedTrees.from_json`),
``null`` for the Gaussian ones. Format 5 adds the segmenter parameter ``relative`` (a boolean;
absent: false). Format 6 stores the boosted trees' node arrays (``left``, ``right``, ``feature``,
``threshold``, ``value``) packed, ``{"dtype": "<i8" | "<f8", "base64": ...}``
(:func:`ctxlog.analysis.jsonfile.unpack_array` checks them), where format 5 has lists of numbers.
Format 7 adds the hmm segmenter's ensemble members (``state.segmenter.state.members_``: a list of
segmenters, each checked as one and with the segmenter's ``states_``, for ``normalize="ensemble"``;
``null`` otherwise; absent in older files). Keys not listed
here are allowed (later versions add keys; earlier readers ignore them); listed keys must have
the listed type and range. Numbers must be finite everywhere in the document (the writer uses
``allow_nan=False``, so NaN or Infinity only appear in a damaged or hand-edited file).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any

from ..errors import ModelError

SCHEMA_VERSION = 7
MAX_DEPTH = 32  # nesting deeper than any model file ctxlog writes (an ensemble's members, the deepest, reach 14)

Check = Callable[[Any, str], None]


class _Invalid(Exception):
    def __init__(self, path: str, expected: str, got: Any) -> None:
        shown = repr(got)
        super().__init__(f"{path or '(top level)'}: expected {expected}, got "
                         f"{shown[:60] + '...' if len(shown) > 60 else shown}")


def _num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def number(lo: float | None = None, hi: float | None = None, *, integer: bool = False) -> Check:
    what = "an integer" if integer else "a number"
    if lo is not None:
        what += f" >= {lo:g}"
    if hi is not None:
        what += f" <= {hi:g}"

    def check(x: Any, path: str) -> None:
        if not _num(x) or (integer and not float(x).is_integer()):
            raise _Invalid(path, what, x)
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise _Invalid(path, what, x)
    return check


def string(x: Any, path: str) -> None:
    if not isinstance(x, str):
        raise _Invalid(path, "a string", x)


def boolean(x: Any, path: str) -> None:
    if not isinstance(x, bool):
        raise _Invalid(path, "true or false", x)


def const(value: Any) -> Check:
    def check(x: Any, path: str) -> None:
        if x != value or type(x) is not type(value):
            raise _Invalid(path, repr(value), x)
    return check


def optional(inner: Check) -> Check:
    """``inner`` or JSON null."""
    def check(x: Any, path: str) -> None:
        if x is not None:
            inner(x, path)
    return check


def either(*options: Check, what: str) -> Check:
    def check(x: Any, path: str) -> None:
        for opt in options:
            try:
                opt(x, path)
                return
            except _Invalid:
                continue
        raise _Invalid(path, what, x)
    return check


def array(item: Check, *, min_len: int = 0, max_len: int | None = None, what: str = "") -> Check:
    def check(x: Any, path: str) -> None:
        if not isinstance(x, list):
            raise _Invalid(path, f"a list{' of ' + what if what else ''}", x)
        if len(x) < min_len:
            raise _Invalid(path, f"a list of at least {min_len} {what or 'items'}", x)
        if max_len is not None and len(x) > max_len:
            raise _Invalid(path, f"a list of at most {max_len} {what or 'items'}", x)
        for i, v in enumerate(x):
            item(v, f"{path}[{i}]")
    return check


def mapping(value: Check, *, key: Check | None = None, min_len: int = 0, what: str = "") -> Check:
    """An object whose every value passes ``value`` (and every key ``key``)."""
    def check(x: Any, path: str) -> None:
        if not isinstance(x, dict):
            raise _Invalid(path, f"an object{' of ' + what if what else ''}", x)
        if len(x) < min_len:
            raise _Invalid(path, f"an object with at least {min_len} {what or 'entries'}", x)
        for k, v in x.items():
            sub = f"{path}.{k}" if path else str(k)
            if key is not None:
                key(k, sub)
            value(v, sub)
    return check


def obj(required: dict[str, Check], optional_keys: dict[str, Check] | None = None,
        extra: Callable[[dict[str, Any], str], None] | None = None, *,
        closed: bool | Callable[[], set[str]] = False) -> Check:
    """An object with ``required`` keys, ``optional_keys`` when present, and an ``extra`` check;
    ``closed``: no other keys (parameters passed to a constructor), or a function giving the
    keys that are allowed (e.g. a constructor's parameter names)."""
    listed = set(required) | set(optional_keys or {})

    def check(x: Any, path: str) -> None:
        if not isinstance(x, dict):
            raise _Invalid(path, f"an object with keys {', '.join(required) or '...'}", x)
        if closed:
            known = closed() if callable(closed) else listed
            for k in x:
                if k not in known:
                    raise _Invalid(f"{path}.{k}" if path else str(k), f"one of the keys {', '.join(sorted(known))}",
                                   k)
        for k, c in required.items():
            sub = f"{path}.{k}" if path else k
            if k not in x:
                raise _Invalid(sub, "this key (it is missing)", "nothing")
            c(x[k], sub)
        for k, c in (optional_keys or {}).items():
            if k in x:
                c(x[k], f"{path}.{k}" if path else k)
        if extra is not None:
            extra(x, path)
    return check


def int_key(k: Any, path: str) -> None:
    try:
        int(k)
    except (TypeError, ValueError):
        raise _Invalid(path, "an integer id as key", k) from None


def _init_params(module: str, cls: str) -> Callable[[], set[str]]:
    """The keyword parameters of ``module.cls.__init__`` (what its ``params`` may hold)."""
    def names() -> set[str]:
        import importlib
        import inspect

        target = getattr(importlib.import_module(module, __package__), cls)
        return {p for p in inspect.signature(target.__init__).parameters if p != "self"}
    return names


def _segmenter_params() -> set[str]:
    from . import segment

    out: set[str] = set()
    for c in segment.METHODS.values():
        out |= _init_params(".segment", c.__name__)()
    return out


FINITE = number()
NONNEG = number(0)

NUMERIC_DTYPES = ("float64", "float32", "int64", "int32", "int16", "int8", "uint8", "bool")


def _shape(x: Any, path: str) -> tuple[int, ...]:
    """The shape of a rectangular nested list of numbers (what ``np.asarray`` needs)."""
    if isinstance(x, list) and x:
        import numpy as np

        try:  # the common case at C speed; anything else is walked for the exact place
            a = np.array(x, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is not None and not np.isnan(a).any():  # None (null) and NaN give NaN: walked below
            return a.shape  # type: ignore[no-any-return]
    if not isinstance(x, list):
        if not _num(x) and not isinstance(x, bool):
            raise _Invalid(path, "a number", x)
        return ()
    shapes = {_shape(v, f"{path}[{i}]") for i, v in enumerate(x)}
    if len(shapes) > 1:
        raise _Invalid(path, "a rectangular array (rows of equal length)", x)
    return (len(x), *(shapes.pop() if shapes else ()))


def ndarray_shape(x: Any, path: str) -> tuple[int, ...]:
    """Check one stored numpy array ``{"ndarray": nested lists, "dtype": name}``; its shape."""
    if not isinstance(x, dict) or set(x) != {"ndarray", "dtype"}:
        raise _Invalid(path, 'an array {"ndarray": [...], "dtype": "float64"}', x)
    if x["dtype"] not in NUMERIC_DTYPES:
        raise _Invalid(f"{path}.dtype", f"one of {', '.join(NUMERIC_DTYPES)}", x["dtype"])
    return _shape(x["ndarray"], f"{path}.ndarray")


# the HSMM segmenter's arrays and their dimensions: S states, F features, D projected dimensions
HSMM_SHAPES: dict[str, tuple[str, ...]] = {
    "states_": ("S",), "feat_mean_": ("F",), "feat_scale_": ("F",), "proj_": ("F", "D"),
    "proj_offset_": ("D",), "means_": ("S", "D"), "covs_": ("S", "D", "D"), "dur_m_": ("S",),
    "dur_q_": ("S",), "trans_": ("S", "S"), "start_": ("S",), "end_": ("S",)}


def _segmenter_state(x: dict[str, Any], path: str) -> None:
    state = x["state"]
    shapes = {k: ndarray_shape(v, f"{path}.state.{k}") for k, v in state.items()
              if isinstance(v, dict) and "ndarray" in v}
    if x.get("kind") != "HSMMSegmenter":
        return
    dims: dict[str, int] = {}
    for k, spec in HSMM_SHAPES.items():
        if k not in state:
            if k == "end_":  # older model files
                continue
            raise _Invalid(f"{path}.state.{k}", "this key (it is missing)", "nothing")
        if k not in shapes:
            raise _Invalid(f"{path}.state.{k}", 'an array {"ndarray": [...], "dtype": ...}', state[k])
        got = shapes[k]
        if len(got) != len(spec):
            raise _Invalid(f"{path}.state.{k}", f"an array of {len(spec)} dimensions ({', '.join(spec)})", got)
        for d, n in zip(spec, got, strict=True):
            if dims.setdefault(d, n) != n or n == 0:
                raise _Invalid(f"{path}.state.{k}", f"dimension {d} = {dims[d]} (shape {spec})", got)
    names = state.get("names_")
    if not isinstance(names, dict):
        raise _Invalid(f"{path}.state.names_", "an object of state names", names)
    boost = state.get("boost_")
    if boost is not None:
        if not isinstance(boost, dict) or not isinstance(boost.get("classes"), list):
            raise _Invalid(f"{path}.state.boost_", "boosted trees (an object with classes, roots, left, ...)", boost)
        states = state["states_"]["ndarray"]
        if not set(boost["classes"]) <= set(states) or len(set(boost["classes"])) != len(boost["classes"]):
            raise _Invalid(f"{path}.state.boost_.classes", f"distinct labels of states_ {states}", boost["classes"])
    members = state.get("members_")
    if members is not None:
        if not isinstance(members, list) or not members:
            raise _Invalid(f"{path}.state.members_", "a list of segmenters (normalize='ensemble') or null", members)
        for i, m in enumerate(members):
            SEGMENTER(m, f"{path}.state.members_[{i}]")
            if m.get("kind") != "HSMMSegmenter" or m["state"]["states_"]["ndarray"] != state["states_"]["ndarray"]:
                raise _Invalid(f"{path}.state.members_[{i}].state.states_",
                               f"an HSMMSegmenter with the segmenter's states {state['states_']['ndarray']}",
                               m["state"].get("states_", {}).get("ndarray") if isinstance(m["state"].get("states_"), dict) else None)
    gate = state.get("gate_")
    if gate is not None:
        GATE(gate, f"{path}.state.gate_")
        for k, want in (("lo", (len(gate["arms"]), dims["S"])), ("hi", (len(gate["arms"]), dims["S"])),
                        ("allowed", (dims["S"], dims["S"]))):
            got = ndarray_shape(gate[k], f"{path}.state.gate_.{k}")
            if got != want:
                raise _Invalid(f"{path}.state.gate_.{k}", f"an array of shape {want} (arms, labels)", got)


def _stat_bounds(x: dict[str, Any], path: str) -> None:
    if "min" in x and "max" in x and x["min"] > x["max"]:
        raise _Invalid(f"{path}.min", f"min <= max ({x['max']!r})", x["min"])


EDGE = array(array(FINITE, min_len=3, max_len=3, what="[min, max, sd]"), what="edge windows")
SUBTASK_STATS = obj({"min": FINITE, "max": FINITE, "mean": FINITE, "sd": NONNEG},
                    {"n": number(0, integer=True), "demos": number(0, integer=True), "sd_min": NONNEG,
                     "sd_max": NONNEG, "sd_floor": NONNEG, "head": EDGE, "tail": EDGE}, extra=_stat_bounds)

CONSTRAINTS_PARAMS = obj({}, {"parameters": array(string, min_len=1, what="parameter names"),
                              "arms": array(string, min_len=1, what="arm names"), "sd_floor_frac": NONNEG},
                         closed=_init_params(".constraints", "SubtaskConstraints"))
CONSTRAINTS = obj({
    "format": const(1), "kind": const("SubtaskConstraints"),
    "params": CONSTRAINTS_PARAMS,
    "state": obj({
        "subtasks_": array(number(integer=True), min_len=1, what="subtask ids"),
        "names_": mapping(string, key=int_key, what="subtask names"),
        "stats_": array(obj({"arm": string, "parameter": string, "unit": string,
                             "stats": mapping(SUBTASK_STATS, key=int_key, min_len=1,
                                              what="per-subtask statistics")}),
                        min_len=1, what="monitored parameters (an empty list switches the monitor off)"),
    }),
})

def _constraints_v2_state(x: dict[str, Any], path: str) -> None:
    """The format-2 arrays: shapes agree, a row of statistics is all null (no samples) or all
    finite (counts may be null) with 0 <= sd and min <= max, edge rows likewise."""
    import numpy as np

    from .constraints import EDGE_WINDOWS_S, STATS

    st = x["state"]
    p = f"{path}.state"
    S, F = len(st["subtasks_"]), len(st["arms_"])
    ids = st["subtasks_"]
    if any(b <= a for a, b in itertools.pairwise(ids)):
        raise _Invalid(f"{p}.subtasks_", "subtask ids in increasing order (rows of stats_ and edges_)", ids)
    for k, n in (("subtask_names_", S), ("parameters_", F), ("units_", F)):
        if len(st[k]) != n:
            raise _Invalid(f"{p}.{k}", f"{n} entries (one per {'subtask' if n == S else 'feature'})", st[k])
    for k, want in (("stats_", (S, F, len(STATS))), ("edges_", (S, F, 2, len(EDGE_WINDOWS_S), 3))):
        try:
            a = np.array(st[k], dtype=float)
        except (TypeError, ValueError):
            raise _Invalid(f"{p}.{k}", f"a rectangular array {list(want)} of numbers or null", st[k]) from None
        if a.shape != want:
            raise _Invalid(f"{p}.{k}", f"an array of shape {list(want)} (subtasks, features, ...)", list(a.shape))
        if k == "stats_":
            core = np.delete(a, [STATS.index("n"), STATS.index("demos")], axis=-1)
            empty = np.isnan(core).all(axis=-1)
            bad = ~empty & np.isnan(core).any(axis=-1)
            if bad.any():
                i, j = np.argwhere(bad)[0]
                raise _Invalid(f"{p}.{k}[{i}][{j}]", "a row of numbers or all null", a[i, j].tolist())
            for col, lo in (("sd", 0.0), ("sd_min", 0.0), ("sd_max", 0.0), ("sd_floor", 0.0), ("n", 0.0),
                            ("demos", 0.0)):
                v = a[..., STATS.index(col)]
                neg = ~np.isnan(v) & (v < lo)
                if neg.any():
                    i, j = np.argwhere(neg)[0]
                    raise _Invalid(f"{p}.{k}[{i}][{j}].{col}", f"a number >= {lo:g}", float(v[i, j]))
            mn, mx = a[..., STATS.index("min")], a[..., STATS.index("max")]
            inv = ~empty & (mn > mx)
            if inv.any():
                i, j = np.argwhere(inv)[0]
                raise _Invalid(f"{p}.{k}[{i}][{j}].min", f"min <= max ({mx[i, j]!r})", float(mn[i, j]))
        else:
            part = np.isnan(a).any(axis=-1) & ~np.isnan(a).all(axis=-1)
            neg = ~np.isnan(a[..., 2]) & (a[..., 2] < 0)
            if (part | neg).any():
                i, j, side, w = np.argwhere(part | neg)[0]
                raise _Invalid(f"{p}.{k}[{i}][{j}][{side}][{w}]", "[min, max, sd >= 0] or all null",
                               a[i, j, side, w].tolist())


CONSTRAINTS_V2 = obj({
    "format": const(2), "kind": const("SubtaskConstraints"),
    "params": CONSTRAINTS_PARAMS,
    "state": obj({
        "subtasks_": array(number(integer=True), min_len=1, what="subtask ids"),
        "subtask_names_": array(string, what="subtask names"),
        "arms_": array(string, min_len=1, what="arms (an empty list switches the monitor off)"),
        "parameters_": array(string, min_len=1, what="parameter names"),
        "units_": array(string, what="units"),
        "stats_": lambda x, p: None, "edges_": lambda x, p: None,  # arrays: checked as a whole below
    }),
}, extra=_constraints_v2_state)

SEGMENTER_PARAMS = obj({}, {
    "frame_rate_hz": number(1e-9), "emission_weight": NONNEG, "max_substates": number(1, integer=True),
    "shrinkage": number(0, 1), "cov_reg": NONNEG, "transition_floor": number(0, 1), "end_floor": number(0, 1),
    "exclude": optional(array(string, what="signal names")), "normalize": string, "warmup_s": NONNEG,
    "grasper_gate": boolean, "relative": boolean},
    closed=_segmenter_params)
SEGMENTER = obj({"format": number(integer=True), "kind": string, "method": string,
                 "state": mapping(lambda x, p: None)}, {"params": SEGMENTER_PARAMS},
                extra=_segmenter_state)
GATE = obj({"stage1": SEGMENTER, "arms": array(string, min_len=1, what="arm names"), "lo": lambda x, p: None,
            "hi": lambda x, p: None, "allowed": lambda x, p: None, "hold": number(0, integer=True)})

PARAMS = obj({}, {
    "method": string, "margins": array(NONNEG, min_len=1, what="margins in sd >= 0"),
    "persistence_ms": NONNEG, "tolerance_ms": optional(NONNEG),
    "parameters": array(string, min_len=1, what="parameter names"), "vision": boolean,
    "segmenter_params": SEGMENTER_PARAMS})

PER_PATH_MARGINS = mapping(mapping(NONNEG, what="margins in sd >= 0"), what="paths")

CALIBRATION = obj({}, {
    "margins": array(NONNEG, what="margins in sd >= 0"), "default_margin_sd": NONNEG,
    "per_parameter": PER_PATH_MARGINS,
    "tolerance_ms": either(NONNEG, mapping(NONNEG), what="a number >= 0 or one per decoding"),
    "transition_windows": optional(mapping(mapping(obj({}, {
        "late_ms": NONNEG, "early_ms": NONNEG, "n": number(0, integer=True),
        "skipped": array(number(integer=True), what="subtask ids")}), what="transition windows"), what="paths")),
    "false_alarm_rate": optional(mapping(optional(array(optional(number(0, 1)))), what="rates per decoding")),
    "per_parameter_false_alarm_rate": mapping(mapping(array(optional(number(0, 1))))),
    "uniform_margin_free_of_alarms": boolean, "safety": NONNEG, "boundary_rule": string,
    "window_cap_frac": NONNEG,
    "subtask_duration_s": mapping(obj({"min": NONNEG}, {"median": NONNEG, "max": NONNEG}), key=int_key),
})

VISION = optional(obj({}, {"camera": string, "rate_hz": number(1e-9), "dtw_threshold": optional(NONNEG),
                           "dtw_factor": NONNEG, "ssim_z": NONNEG, "ssim_min_drop": NONNEG,
                           "reference_track": optional(array(either(FINITE, array(FINITE),
                                                                    what="a number or a list of numbers")))}))

def _model(fmt: int, constraints: Check) -> Check:
    return obj({
        "format": const(fmt), "kind": const("ctxlog.ContextModel"), "params": PARAMS,
        "state": obj({
            "label_kind": optional(string),
            "subtasks": mapping(string, key=int_key, min_len=1, what="subtask names by id"),
            "reference_transitions": obj({"sequence": array(number(integer=True), what="subtask ids")},
                                         {"fractions": array(FINITE)}),
            "segmenter": SEGMENTER, "constraints": constraints, "calibration": CALIBRATION,
        }, {"vision": VISION}),
    }, {"ctxlog_version": string, "provenance": mapping(lambda x, p: None)})


MODELS = {1: _model(1, CONSTRAINTS), **{f: _model(f, CONSTRAINTS_V2) for f in (2, 3, 4, 5, 6, 7)}}


def _finite_everywhere(x: Any, path: str, depth: int = 0) -> None:
    if depth > MAX_DEPTH:
        raise _Invalid(path, f"at most {MAX_DEPTH} levels of nesting", "deeper")
    if isinstance(x, float) and not math.isfinite(x):
        raise _Invalid(path, "a finite number", x)
    if isinstance(x, dict):
        for k, v in x.items():
            _finite_everywhere(v, f"{path}.{k}" if path else str(k), depth + 1)
    elif isinstance(x, list):
        try:  # a list of numbers whose sum is finite holds no NaN or infinity
            if math.isfinite(sum(x)):
                return
        except (TypeError, OverflowError):  # not all numbers (nested lists, strings, objects, null)
            pass
        for i, v in enumerate(x):
            _finite_everywhere(v, f"{path}[{i}]", depth + 1)


def validate_model(doc: Any, source: str = "<model>") -> None:
    """Check a parsed model file against the schema (version :data:`SCHEMA_VERSION`).

    Raises:
        ModelError: naming ``source``, the key path and what was expected there.
    """
    fmt = doc.get("format") if isinstance(doc, dict) else None
    if isinstance(doc, dict) and doc.get("kind") == "ctxlog.ContextModel" and fmt not in (*MODELS, None):
        raise ModelError(f"{source}: model format {fmt!r}; this ctxlog reads formats {', '.join(map(str, MODELS))} "
                         f"(model schema v{SCHEMA_VERSION})")
    try:
        _finite_everywhere(doc, "")
        MODELS[fmt if fmt in MODELS else max(MODELS)](doc, "")
    except _Invalid as err:
        raise ModelError(f"{source}: invalid model file (schema v{SCHEMA_VERSION}): {err}") from None
    except RecursionError:
        raise ModelError(f"{source}: invalid model file: nested too deeply") from None


__all__ = ["SCHEMA_VERSION", "validate_model"]
