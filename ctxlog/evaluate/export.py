"""An annotated log as tables: one row per kinematics sample, and one row per violation.

``samples`` (one row per sample of ``/kinematics/left``, or of the first arm present):

- ``t_ns`` (int64, ns since the Unix epoch), ``t_s`` (float64, s since the log's first sample);
- per arm (``left_``, ``right_``): ``x_m``, ``y_m``, ``z_m`` (m), ``qx``..``qw`` (unit quaternion),
  ``grasper_rad`` (rad), ``vx_mps``, ``vy_mps``, ``vz_mps`` (m/s) where the log has them, the arm's
  sample nearest in time;
- ``subtask_offline`` / ``subtask_causal`` (int, the label id; null = unlabelled) and their
  ``*_name`` columns (JIGSAWS gestures with their names, e.g. "G8 Orienting needle"), from
  ``/ctxlog/subtask[_causal]``;
- ``violation_offline`` / ``violation_causal`` (bool): a violation found on that decoding spans the sample;
- ``error_probability_offline`` / ``_causal`` (float, 0..1) and ``predicted_error_offline`` /
  ``_causal`` (bool) where the model has an executional-error detector;
- one column pair per ground-truth label channel ``/labels/<kind>``: ``truth_<kind>`` (int, null
  = unlabelled: frames outside the labelled clips are *not* error-free) and ``truth_<kind>_name``.

``violations``: ``start_ns``, ``end_ns`` (int64), ``start_s``, ``end_s``, ``duration_s`` (s from the
log start), ``decoding``, ``arm``, ``parameter``, ``bound``, ``subtask`` (int), ``subtask_name``,
``limit``, ``extreme``, ``excess`` (float64, in ``unit``), ``unit``, ``margin_sd``.

Both load with pandas in one line: ``pd.read_parquet("X.samples.parquet")`` or ``pd.read_csv(...)``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from ..errors import InputError, OutputError
from ..log import UNLABELLED, Analysis, Key, LogReader, Topic, decoding_of
from ..log.schemas import readable_label

FORMATS = ("csv", "parquet")
_ARMS = ("left", "right")


def _nearest(src: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(src, t), 1, max(1, len(src) - 1))
    prev = np.clip(i - 1, 0, len(src) - 1)
    i = np.clip(i, 0, len(src) - 1)
    return np.where(np.abs(src[i] - t) < np.abs(src[prev] - t), i, prev)


def _labels_columns(cols: dict[str, pa.Array], r: LogReader, topic: str, name: str, t: np.ndarray) -> None:
    lb = r.labels(topic)
    ids = lb.at(t)
    lab = ids != UNLABELLED
    cols[name] = pa.array(ids, pa.int64(), mask=~lab)
    cols[f"{name}_name"] = pa.array([readable_label(lb.names.get(int(i), str(int(i))), int(i)) if ok else None
                                     for i, ok in zip(ids.tolist(), lab.tolist(), strict=True)], pa.string())


def _spans_mask(t: np.ndarray, spans: list[tuple[int, int]]) -> np.ndarray:
    out = np.zeros(len(t), bool)
    for a, b in spans:
        out[np.searchsorted(t, a):np.searchsorted(t, b, side="right")] = True
    return out


def export_tables(path: str | os.PathLike[str]) -> tuple[pa.Table, pa.Table]:
    """(samples, violations) of an annotated (or plain) canonical log; see the module docstring."""
    path = Path(path)
    with LogReader(path) as r:
        arms = [a for a in _ARMS if r.has(Topic.kinematics(a))]
        if not arms:
            raise InputError(f"{path}: no /kinematics/left or /kinematics/right channel to export")
        kins = {a: r.kinematics(Topic.kinematics(a)) for a in arms}
        t = kins[arms[0]].t_ns
        if len(t) == 0:
            raise InputError(f"{path}: {Topic.kinematics(arms[0])} has no samples")
        cols: dict[str, pa.Array] = {"t_ns": pa.array(t, pa.int64()),
                                     "t_s": pa.array((t - t[0]) / 1e9, pa.float64())}
        for a, k in kins.items():
            j = _nearest(k.t_ns, t)
            if k.position is not None:
                for c, name in enumerate(("x_m", "y_m", "z_m")):
                    cols[f"{a}_{name}"] = pa.array(k.position[j, c])
            if k.orientation is not None:
                for c, name in enumerate(("qx", "qy", "qz", "qw")):
                    cols[f"{a}_{name}"] = pa.array(k.orientation[j, c])
            if k.grasper_angle is not None:
                cols[f"{a}_grasper_rad"] = pa.array(k.grasper_angle[j])
            if k.linear_velocity is not None:
                for c, name in enumerate(("vx_mps", "vy_mps", "vz_mps")):
                    cols[f"{a}_{name}"] = pa.array(k.linear_velocity[j, c])
        for p, topic in (("offline", Analysis.SUBTASK), ("causal", Analysis.SUBTASK_CAUSAL)):
            if r.has(topic):
                _labels_columns(cols, r, topic, f"subtask_{p}", t)
        events = r.events(Analysis.VIOLATIONS) if r.has(Analysis.VIOLATIONS) else []
        for p in ("offline", "causal"):
            if r.has(Analysis.VIOLATIONS):
                spans = [(e.start_ns, e.end_ns) for e in events if decoding_of(e.metadata, None) == p]
                cols[f"violation_{p}"] = pa.array(_spans_mask(t, spans))
        for p in Analysis.DECODINGS:
            for kind, topic in (("error_probability", Analysis.error_probability(p)),
                                ("predicted_error", Analysis.predicted_error(p))):
                if r.has(topic):
                    ts, vs = r.scalars(topic)
                    v = vs[_nearest(ts, t)] if len(ts) else np.full(len(t), np.nan)
                    cols[f"{kind}_{p}"] = pa.array(v > 0.5) if kind == "predicted_error" else pa.array(v)
        for topic in sorted(x for x in r.topics if x.startswith(Topic.LABEL_PREFIX)):
            if r.channel(topic).schema == "ctxlog.Label":
                _labels_columns(cols, r, topic, "truth_" + topic[len(Topic.LABEL_PREFIX):].replace("/", "_"), t)
    samples = pa.table(cols)
    t0 = int(t[0])
    rows: dict[str, list[object]] = {k: [] for k in (
        "start_ns", "end_ns", "start_s", "end_s", "duration_s", Key.DECODING, "arm", "parameter", "bound", "subtask",
        "subtask_name", "limit", "extreme", "excess", "unit", "margin_sd")}
    for e in events:
        m = e.metadata
        try:
            lim, ext = float(m["limit"]), float(m["extreme"])
            dec = decoding_of(m, None)  # logs annotated before the key "decoding" name it "path"
            if dec is None:
                raise KeyError(Key.DECODING)
            vals = {"start_ns": e.start_ns, "end_ns": e.end_ns, "start_s": (e.start_ns - t0) / 1e9,
                    "end_s": (e.end_ns - t0) / 1e9, "duration_s": (e.end_ns - e.start_ns) / 1e9,
                    Key.DECODING: dec, "arm": m["arm"], "parameter": m["parameter"], "bound": m["bound"],
                    "subtask": int(m["subtask"]), "subtask_name": m.get("subtask_name", ""), "limit": lim,
                    "extreme": ext, "excess": abs(ext - lim), "unit": m.get("unit", ""),
                    "margin_sd": float(m.get("margin_sd", "nan"))}
        except (KeyError, ValueError) as err:
            raise InputError(f"{path}: /ctxlog/violations event at {e.start_ns} ns lacks or mangles "
                             f"{err} (expected the keys of docs/log-format.md)") from None
        for name, v in vals.items():
            rows[name].append(v)
    types = {"start_ns": pa.int64(), "end_ns": pa.int64(), "subtask": pa.int64(), Key.DECODING: pa.string(),
             "arm": pa.string(), "parameter": pa.string(), "bound": pa.string(), "subtask_name": pa.string(),
             "unit": pa.string()}
    viol = pa.table({k: pa.array(v, types.get(k, pa.float64())) for k, v in rows.items()})
    return samples, viol


def export_log(path: str | os.PathLike[str], out_prefix: str | os.PathLike[str], *,
               formats: tuple[str, ...] = FORMATS, overwrite: bool = False) -> list[Path]:
    """Write ``<out_prefix>.samples.<fmt>`` and ``<out_prefix>.violations.<fmt>`` for each format
    (each written to ``name.part`` and renamed, so no half-written table is left)."""
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise InputError(f"export formats: expected some of {', '.join(FORMATS)}, got {list(formats)}")
    samples, viol = export_tables(path)
    prefix = Path(out_prefix)
    if not prefix.parent.is_dir():
        raise OutputError(f"{prefix.parent}: no such directory for the export")
    outs = [prefix.with_name(f"{prefix.name}.{kind}.{fmt}") for fmt in formats for kind in ("samples", "violations")]
    if not overwrite:
        there = [str(o) for o in outs if o.exists()]
        if there:
            raise OutputError(f"{', '.join(there)}: exists (pass --force to replace)")
    written = []
    try:
        for fmt in formats:
            for kind, table in (("samples", samples), ("violations", viol)):
                out = prefix.with_name(f"{prefix.name}.{kind}.{fmt}")
                part = out.with_name(out.name + ".part")
                if fmt == "csv":
                    pacsv.write_csv(table, part)
                else:
                    pq.write_table(table, part, compression="zstd")
                os.replace(part, out)
                written.append(out)
    finally:
        for fmt in formats:
            for kind in ("samples", "violations"):
                p = prefix.with_name(f"{prefix.name}.{kind}.{fmt}.part")
                if p.exists():
                    p.unlink()
    return written


__all__ = ["FORMATS", "export_log", "export_tables"]
