"""COMPASS-style CSV (one row per 30 Hz frame) -> kinematics + per-frame context-state labels.

Columns: ``PSML_position_x,y,z`` (m), ``PSML_velocity_x,y,z`` (m/s), ``PSML_orientation_x,y,z,w``
(quaternion), ``PSML_gripper_angle`` (rad), the same for ``PSMR_``, image keypoints (ignored),
the context state variables (``left_holding``, ``left_contact``, ``right_holding``,
``right_contact``, ``needle_state``: integers) and ``label`` (a gesture ``Gk`` or ``-``).

PSML -> ``/kinematics/left``, PSMR -> ``/kinematics/right`` (note: COMPASS's PSML/PSMR are
JIGSAWS slave right/left, see ../shared/data/JIGSAWS_Knot_Tying/PROVENANCE.md). Each state
variable becomes ``/labels/<name>`` (ids = the integer value, names ``<name>=<value>``).
There is no time column: row k (1-based) is stamped ``t0 + (k - 1) / 30 s`` like JIGSAWS.

Files whose rows are empty (as published in MTRSAP's demo) are refused with a diagnosis, or
with ``data_rows_only=True`` only the rows holding data are converted (a repair is recorded).
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

from .common import ConversionReport, Repairs, row_ranges, write_provenance
from .errors import BadInputError, EmptyDataError
from .jigsaws import JIGSAWS_T0_NS, RATE_HZ

STATE_VARS = ("left_holding", "left_contact", "right_holding", "right_contact", "needle_state")
ARMS = {"PSML": "left", "PSMR": "right"}
FIELDS = {"position": ("position_x", "position_y", "position_z"),
          "linear_velocity": ("velocity_x", "velocity_y", "velocity_z"),
          "orientation": ("orientation_x", "orientation_y", "orientation_z", "orientation_w"),
          "grasper_angle": ("gripper_angle",)}


def looks_like_compass(path: Path) -> bool:
    try:
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
    except (OSError, UnicodeDecodeError):
        return False
    return "PSML_position_x" in header or "PSMR_position_x" in header


def convert_compass(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
                    t0_ns: int | None = None, strict: bool = False, force: bool = False,
                    data_rows_only: bool = False, **_: Any) -> ConversionReport:
    src = Path(src)
    if not src.is_file():
        raise BadInputError(f"{src}: no such file")
    with open(src, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise EmptyDataError(f"{src}: empty file (expected a COMPASS header row)")
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    while body and not body[-1]:
        body.pop()  # a trailing blank line is not a row
    col = {h: i for i, h in enumerate(header)}
    n = len(body)
    if n == 0:
        raise EmptyDataError(f"{src}: no data rows after the header")
    wrong = np.array([len(r) != len(header) for r in body])
    empty = np.array([not any(c.strip() for c in r) for r in body])
    data_rows = np.flatnonzero(~empty & ~wrong)
    diag = (f"{len(data_rows)} of {n} rows hold data"
            + (f" (rows {row_ranges(data_rows + 1)})" if len(data_rows) else "")
            + (f"; rows {row_ranges(np.flatnonzero(empty) + 1)} of {n} are empty (only commas)"
               if empty.any() else "")
            + (f"; rows {row_ranges(np.flatnonzero(wrong & ~empty) + 1)} have a wrong column count "
               f"(expected {len(header)})" if (wrong & ~empty).any() else ""))
    repairs = Repairs(strict=strict)
    if empty.any() or wrong.any():
        if not data_rows_only or len(data_rows) == 0:
            raise EmptyDataError(f"{src}: " + diag + ("; pass --data-rows-only to convert only the rows with data"
                                         if len(data_rows) else ""))
        repairs.add("dropped_empty_rows", str(src), diag + "; converted only the rows with data")
    t0 = JIGSAWS_T0_NS if t0_ns is None else int(t0_ns)
    t_all = t0 + np.round(np.arange(n) * (1e9 / RATE_HZ)).astype(np.int64)
    report = ConversionReport("compass", [str(src)], str(dst))

    cells = np.array([body[i] for i in data_rows], dtype=str).reshape(len(data_rows), len(header))

    def numeric(name: str) -> np.ndarray:
        """Column ``name`` of the data rows as float (empty -> NaN), vectorized."""
        c = col[name]
        raw = np.char.strip(cells[:, c])
        raw = np.where(raw == "", "nan", raw)
        try:
            return raw.astype(np.float64)
        except ValueError:
            for k, v in enumerate(raw.tolist()):
                try:
                    float(v)
                except ValueError:
                    raise BadInputError(f"{src}: line {data_rows[k] + 2} column {c + 1} ({name}): "
                                        f"{v!r} is not a number") from None
            raise

    t = t_all[data_rows]
    with LogWriter(dst, overwrite=force) as w:
        for prefix, arm in ARMS.items():
            if f"{prefix}_position_x" not in col:
                continue
            kw = {}
            for fld, names in FIELDS.items():
                if all(f"{prefix}_{nm}" in col for nm in names):
                    a = np.column_stack([numeric(f"{prefix}_{nm}") for nm in names])
                    kw[fld] = a[:, 0] if fld == "grasper_angle" else a
            kin = Kinematics(t_ns=t, **kw)
            ok = np.isfinite(np.column_stack([v.reshape(len(t), -1) for v in kw.values()])).all(axis=1)
            if not ok.all():
                repairs.add("dropped_nan_rows", f"{src} line {row_ranges(data_rows[~ok] + 2)}",
                            f"{prefix}: dropped {int((~ok).sum())} rows with empty or NaN kinematics")
                kin = kin.select(ok)
            if kin.orientation is not None and len(kin):  # the CSV has the quaternion columns
                nq = np.linalg.norm(kin.orientation, axis=1)
                kin.orientation = kin.orientation / nq[:, None]
            topic = Topic.kinematics(arm)
            w.write_kinematics(topic, kin, {"arm": arm, "robot": "davinci", "source_rate_hz": "30",
                                            "source_columns": f"{prefix}_*"})
            report.rows[topic] = len(kin)
            report.rate_hz[topic] = RATE_HZ
        end = int(t[-1]) + round(1e9 / RATE_HZ)
        for var in STATE_VARS:
            if var not in col:
                continue
            v = numeric(var)
            ids = np.where(np.isfinite(v), v, -1).astype(np.int64)
            id_names = {int(i): f"{var}={int(i)}" for i in np.unique(ids) if i >= 0}
            lab = Labels.from_samples(t, ids, id_names, end_ns=end)
            w.write_labels(Topic.label(var), lab, kind=var, metadata={"source": src.name})
            report.rows[Topic.label(var)] = len(lab.ids)
        if "label" in col:
            text = np.char.strip(cells[:, col["label"]])
            is_g = np.char.startswith(text, "G") & np.char.isdigit(np.char.lstrip(text, "G"))
            ids = np.where(is_g, np.char.lstrip(text, "G"), "-1").astype(np.int64)
            if (ids >= 0).any():
                lab = Labels.from_samples(t, ids, {int(g): f"G{g}" for g in np.unique(ids) if g >= 0},
                                          end_ns=end)
                w.write_labels(Topic.LABEL_GESTURE, lab, kind="gesture", metadata={"source": src.name})
                report.rows[Topic.LABEL_GESTURE] = len(lab.ids)
            else:
                report.notes.append("label column holds no gesture (only '-' or empty)")
        write_provenance(w, "compass", [src], converter="compass",
                         original_units={"position": "m", "velocity": "m/s", "orientation": "quaternion",
                                         "gripper_angle": "rad"},
                         original_rates_hz={"kinematics": RATE_HZ}, t0_ns=str(t0),
                         clock="row k at t0 + (k-1)/30 s", rows_with_data=len(data_rows), rows=n,
                         state_variables=json.dumps([v for v in STATE_VARS if v in col]))
        repairs.write(w)
    report.start_ns, report.end_ns = int(t[0]), int(t[-1])
    report.repairs = repairs.items
    return report
