"""Raven II ``raven_state`` recordings exported with ``rostopic echo -p`` (CSV) -> canonical log.

Two layouts are accepted:

* the full export: ``%time, field.hdr.seq, field.hdr.stamp, field.hdr.frame_id, field.runlevel,
  field.pos0..5, field.pos_d0..5, field.ori0..17, field.jpos0..15, field.grasp_d0..1,
  field.seg_label, ...`` (any subset; unknown columns are ignored);
* the array variant ``%time, field0..field5`` (left x, y, z, right x, y, z in micrometres), as in
  raven2_sim's ``teleop_data/range.csv`` (its max/min summary columns are detected and ignored).

Units in: ``pos``/``pos_d`` micrometres, ``jpos`` degrees, ``grasp_d`` radians, times int ns.
Units out: m, rad, int64 ns. Arm mapping: pos 0-2 / jpos 0-7 / grasp_d0 = left (gold),
pos 3-5 / jpos 8-15 / grasp_d1 = right (green).

The file is parsed in ~1 MiB blocks by Arrow's C++ CSV reader (pyarrow, installed with
rerun-sdk) with explicit column types, and written in blocks, so memory does not grow with the
file length.
"""

from __future__ import annotations

import csv
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

from .common import (
    MAX_LISTED,
    ConversionReport,
    Repairs,
    hash_in_background,
    listed,
    listed_s,
    matrices_to_quaternions,
    mean_rate,
    write_provenance,
)
from .errors import BadInputError, EmptyDataError

SUBTASK_NAMES = {0: "Start", 1: "Moving to the block", 2: "Grabbing the block", 3: "Moving up",
                 4: "Moving to the receptacle", 5: "Dropping the block", 6: "End"}
ARRAY_WIDTH = {"pos": 6, "pos_d": 6, "ori": 18, "jpos": 16, "grasp_d": 2}
SCALARS = ("runlevel", "seg_label")
ARMS = ("left", "right")
UM = 1e-6  # micrometres -> m
DEFAULT_RUNLEVELS = (2, 3)
REORDER_WINDOW = 1024  # rows held back per block so slightly out-of-order stamps can be sorted
MAX_ABS_VALUE = 1e12  # |cell| beyond this (source units: um, deg, counts) is treated like NaN: no Raven field
# comes near it, and 1e308-like values overflow to inf in the unit conversion and velocities
ORIGINAL_UNITS = {"pos": "um", "pos_d": "um", "ori": "rotation matrix (3x3 per arm)",
                  "jpos": "deg", "grasp_d": "rad", "%time": "ns", "field.hdr.stamp": "ns"}
_NAME = re.compile(r"^field\.([A-Za-z_]+?)(\d+)$")


@dataclass
class RavenLayout:
    """Which CSV columns hold what (0-based column indices)."""

    names: list[str]
    variant: str  # "raven_state" | "array"
    time_col: int
    time_name: str
    arrays: dict[str, dict[int, int]] = field(default_factory=dict)  # field -> {element: column}
    scalars: dict[str, int] = field(default_factory=dict)
    ignored: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def used(self) -> list[int]:
        cols = [self.time_col, *self.scalars.values()]
        for m in self.arrays.values():
            cols.extend(m.values())
        return sorted(set(cols))

    @property
    def data_cols(self) -> list[int]:
        """The used columns other than the time column (file order)."""
        return [c for c in self.used if c != self.time_col]


def read_header(path: Path) -> list[str]:
    """The column names of line 1 (a UTF-8 byte-order mark, as Excel writes, is skipped).

    Raises:
        BadInputError: line 1 is not UTF-8 text; UTF-16 files are named as such.
    """
    with open(path, "rb") as f:
        line = f.readline(1 << 20)
    if line.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise BadInputError(f"{path}: UTF-16 text; the Raven converter reads UTF-8 (with or without a "
                            f"byte-order mark): save the CSV as UTF-8")
    try:
        text = line.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as err:
        raise BadInputError(f"{path}: line 1: not a text CSV header ({err})") from None
    return [c.strip() for c in text.rstrip("\r\n").split(",")]


def looks_like_raven_csv(path: Path) -> bool:
    """A ``rostopic echo -p`` CSV with raven_state or field0.. columns."""
    try:
        names = read_header(path)
    except (OSError, BadInputError):
        return False
    if not names or names[0] != "%time":
        return False
    return any(n.startswith("field.") and (m := _NAME.match(n)) is not None and m.group(1) in ARRAY_WIDTH
               for n in names) or "field0" in names


def layout(path: Path, names: list[str], time_source: str = "stamp") -> RavenLayout:
    """Map the header onto raven_state fields."""
    if not names or names[0] != "%time":
        raise BadInputError(f"{path}: line 1: expected a `rostopic echo -p` header starting with "
                            f"'%time', found {','.join(names[:4])!r}")
    idx = {n: i for i, n in enumerate(names) if n}
    arrays: dict[str, dict[int, int]] = {}
    scalars: dict[str, int] = {}
    ignored: list[str] = []
    notes: list[str] = []
    if any(n.startswith("field.") for n in names):
        variant = "raven_state"
        for i, n in enumerate(names):
            m = _NAME.match(n)
            if m and m.group(1) in ARRAY_WIDTH and int(m.group(2)) < ARRAY_WIDTH[m.group(1)]:
                arrays.setdefault(m.group(1), {})[int(m.group(2))] = i
            elif n.startswith("field.") and n[6:] in SCALARS:
                scalars[n[6:]] = i
            elif i and n not in ("field.hdr.stamp",):
                ignored.append(n or f"column {i + 1}")
    elif "field0" in idx:
        variant = "array"
        arrays["pos"] = {k: idx[f"field{k}"] for k in range(6) if f"field{k}" in idx}
        ignored = [n or f"column {i + 1}" for i, n in enumerate(names)
                   if i and not re.fullmatch(r"field[0-5]", n)]
        notes.append("array variant: field0..5 read as pos (left x,y,z, right x,y,z; micrometres)")
    else:
        raise BadInputError(f"{path}: line 1: no raven_state columns (expected field.pos0.., "
                            f"field.pos_d0.., field.jpos0.. or field0..)")
    if time_source not in ("stamp", "receive"):
        raise BadInputError(f"time source must be 'stamp' or 'receive', got {time_source!r}")
    if time_source == "stamp" and "field.hdr.stamp" in idx:
        tcol, tname = idx["field.hdr.stamp"], "field.hdr.stamp"
    else:
        if time_source == "stamp":
            notes.append("no field.hdr.stamp column: using %time (receive time)")
        tcol, tname = 0, "%time"
    if not any(arrays.values()):
        raise BadInputError(f"{path}: line 1: no pos/pos_d/ori/jpos/grasp_d columns to convert")
    return RavenLayout(names, variant, tcol, tname, arrays, scalars, ignored, notes)


def _csv_rows(path: Path, f: Any) -> Any:
    """``csv.reader(f)`` whose errors (an unbalanced quote swallowing the rest of the file, ...)
    are BadInputErrors naming the line."""
    rd = csv.reader(f)
    done = 0  # the last line of the last complete row
    try:
        for row in rd:
            done = rd.line_num
            yield row
    except csv.Error as err:
        raise BadInputError(f"{path}: line {done + 1}: not a CSV row ({err}; an unbalanced quote?)") from None


def _check_stamps(path: Path, lay: RavenLayout, n: int = 50) -> None:
    """Header stamps that are all zero on the first rows (publisher never set them): use %time."""
    if lay.time_name != "field.hdr.stamp":
        return
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        rows = [r for _, r in zip(range(n + 1), _csv_rows(path, f), strict=False)][1:]
    vals = [r[lay.time_col].strip() for r in rows if len(r) > lay.time_col]
    if vals and all(v in ("0", "") for v in vals):
        lay.time_col, lay.time_name = 0, "%time"
        lay.notes.append(f"field.hdr.stamp is 0 on the first {len(vals)} rows (never set): "
                         f"using %time (receive time)")


def _sniff_summary(path: Path, lay: RavenLayout, n: int = 50) -> None:
    """Notice columns outside the layout that hold values on a few leading rows only (range.csv's
    max/min summary): they are not data, say so."""
    unused = [i for i in range(len(lay.names)) if i not in set(lay.used)]
    if not unused:
        return
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        rows = [r for _, r in zip(range(n + 1), _csv_rows(path, f), strict=False)][1:]
    filled = {i: [k for k, r in enumerate(rows) if i < len(r) and r[i].strip()] for i in unused}
    summary = sorted(i for i, ks in filled.items() if ks and len(ks) <= 5 and max(ks) < 5)
    if summary:
        labels = sorted({rows[k][i].strip() for i in summary for k in filled[i]
                         if not _isnum(rows[k][i])})
        rws = sorted({k + 1 for i in summary for k in filled[i]})
        lay.notes.append(f"columns {summary[0] + 1}-{summary[-1] + 1} hold a summary on data rows "
                         f"{listed(rws)} only ({', '.join(labels) or 'values'}): not data, ignored")


def _isnum(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------------------------
# raven_state arrays -> per-arm Kinematics (shared with the rosbag converter)


def arm_kinematics(t_ns: np.ndarray, arrays: dict[str, np.ndarray], present: dict[str, set[int]],
                   *, ori_order: str = "row", notes: list[str] | None = None
                   ) -> tuple[dict[str, Kinematics], dict[str, np.ndarray]]:
    """raven_state arrays in source units (pos um, jpos deg, grasp_d rad; each float[n, width])
    -> ({"left": Kinematics, "right": ...} in SI, {"left": bad-orientation mask, ...}).

    ``present`` says which elements exist (a CSV may hold any subset). If only ``pos_d`` exists it
    becomes the position (and a note says so).
    """
    out: dict[str, Kinematics] = {}
    bad: dict[str, np.ndarray] = {}
    for a, arm in enumerate(ARMS):
        kw: dict[str, Any] = {}
        p3 = set(range(3 * a, 3 * a + 3))
        has_pos = p3 <= present.get("pos", set())
        has_pd = p3 <= present.get("pos_d", set())
        if has_pos:
            kw["position"] = arrays["pos"][:, 3 * a:3 * a + 3] * UM
            if has_pd:
                kw["position_desired"] = arrays["pos_d"][:, 3 * a:3 * a + 3] * UM
        elif has_pd:
            kw["position"] = arrays["pos_d"][:, 3 * a:3 * a + 3] * UM
            if notes is not None:
                notes.append(f"{arm} arm: no measured pos columns, using pos_d (desired) as position")
        if set(range(9 * a, 9 * a + 9)) <= present.get("ori", set()):
            q, b = matrices_to_quaternions(arrays["ori"][:, 9 * a:9 * a + 9], ori_order)
            kw["orientation"] = q
            bad[arm] = b
        jp = sorted(i for i in present.get("jpos", set()) if 8 * a <= i < 8 * a + 8)
        if jp:
            kw["joint_positions"] = np.deg2rad(arrays["jpos"][:, jp])
        if a in present.get("grasp_d", set()):
            kw["grasper_angle"] = arrays["grasp_d"][:, a]
        if "position" not in kw and not kw:
            continue
        out[arm] = Kinematics(t_ns=t_ns, **kw)
    return out, bad


def arm_metadata(arm: str, rate_hz: float, source: str) -> dict[str, str]:
    return {"arm": arm, "robot": "raven2", "source_rate_hz": f"{rate_hz:.3f}",
            "source_units": "pos,pos_d=um; jpos=deg; grasp_d=rad", "source": source}


# --------------------------------------------------------------------------------------------
# Block-wise CSV conversion


class _Worker:
    """One background thread running submitted calls in order (LogWriter is used from it only
    while blocks stream; zstd and numpy release the GIL, so this overlaps with parsing)."""

    def __init__(self, depth: int = 2) -> None:
        import queue
        import threading

        self._q: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._err: BaseException | None = None
        self._th = threading.Thread(target=self._run, name="ctxlog-write", daemon=True)
        self._th.start()

    def _run(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            if self._err is None:
                try:
                    job[0](*job[1:])
                except BaseException as err:  # re-raised in the caller's thread
                    self._err = err

    def submit(self, fn: Any, *args: Any) -> None:
        if self._err is not None:
            raise self._err
        self._q.put((fn, *args))

    def close(self, quiet: bool = False) -> None:
        """Finish the queued calls; raise the first error unless ``quiet``."""
        if self._th.is_alive():
            self._q.put(None)
            self._th.join()
        if not quiet:
            self.raise_error()

    def raise_error(self) -> None:
        if self._err is not None:
            raise self._err


class _Stream:
    """Sorts, de-duplicates, filters and writes blocks of rows (bounded memory)."""

    def __init__(self, w: LogWriter, path: Path, lay: RavenLayout, runlevels: set[int] | None,
                 repairs: Repairs, ori_order: str) -> None:
        self.w, self.path, self.lay, self.runlevels = w, path, lay, runlevels
        self.out = _Worker()  # encodes + compresses blocks while the next block is prepared
        self.repairs, self.ori_order = repairs, ori_order
        self.pos = {c: k for k, c in enumerate(lay.data_cols)}  # file column -> row of a block
        self.carry_t = np.zeros(0, np.int64)
        self.carry_v = np.zeros((len(self.pos), 0))  # column-major: one row per data column
        self.last_raw: int | None = None
        self.last_written: int | None = None
        self.rows_in = 0
        self.written = 0
        self.dropped: dict[str, int] = {}
        self.first_t: int | None = None
        self.backwards: list[int] = []
        self.duplicates: list[int] = []
        self.late: list[int] = []
        self.nan_at: list[int | str] = []  # a row's time (ns) or "data row N"
        self.n_back = self.n_dup = self.n_late = self.n_nan = 0
        self.bad_ori = {arm: 0 for arm in ARMS}
        self.bad_ori_at: dict[str, list[int]] = {arm: [] for arm in ARMS}
        self.label_t: list[np.ndarray] = []
        self.label_id: list[np.ndarray] = []
        self.last_label: int | None = None
        self.counts: dict[str, int] = {}
        self.notes: list[str] = []
        self.present = {f: set(m) for f, m in lay.arrays.items()}

    def _drop(self, reason: str, n: int) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + n

    def feed(self, t: np.ndarray, t_valid: np.ndarray, vs: list[np.ndarray], final: bool = False) -> None:
        """One block: ``t`` int64[n] ns, ``t_valid`` bool[n], ``vs`` its rows as consecutive
        pieces float64[data columns, n_i] (column-major, source units; see
        :attr:`RavenLayout.data_cols`), joined here in one copy with the rows carried over."""
        n = len(t)
        row0 = self.rows_in
        self.rows_in += n
        neg = t_valid & (t < 0)
        if neg.any():
            _negative_time(self.path, self.lay, int(t[np.flatnonzero(neg)[0]]))
        # rows with a missing time or an empty / NaN / infinite / out-of-range / non-numeric cell
        # in a used column (max and min are NaN when a cell is)
        in_range = [(p.max(axis=0) <= MAX_ABS_VALUE) & (p.min(axis=0) >= -MAX_ABS_VALUE) for p in vs]
        bad = ~t_valid | ~np.concatenate(in_range) if vs else ~t_valid
        sel = ~bad  # rows kept, over the block
        if bad.any():
            idx = np.flatnonzero(bad)
            self.n_nan += len(idx)
            for i in idx[:MAX_LISTED - len(self.nan_at)] if len(self.nan_at) < MAX_LISTED else []:
                self.nan_at.append(int(t[i]) if t_valid[i] else f"data row {row0 + i + 1}")
            t = t[sel]
        if len(t):
            d = np.diff(np.r_[t[:1] if self.last_raw is None else self.last_raw, t])
            back = np.flatnonzero(d < 0)
            self.n_back += len(back)
            self.backwards.extend(t[back][:MAX_LISTED].tolist())
            self.last_raw = int(t[-1])
        # runlevel filter (E-stop/init rows are not surgical motion)
        if self.runlevels is not None and "runlevel" in self.lay.scalars and vs:
            row = self.pos[self.lay.scalars["runlevel"]]
            rl = np.concatenate([p[row] for p in vs])[sel]
            keep = np.isin(rl, list(self.runlevels))
            if not keep.all():
                self._drop(f"runlevel not in {sorted(self.runlevels)}", int((~keep).sum()))
                t = t[keep]
                sel[sel] = keep
        pieces = [self.carry_v]
        start = 0
        for p in vs:
            k = sel[start:start + p.shape[1]]
            start += p.shape[1]
            pieces.append(p if k.all() else p[:, k])
        t = np.r_[self.carry_t, t]
        v = np.concatenate(pieces, axis=1)
        if len(t) > 1 and (np.diff(t) < 0).any():
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[:, order]
        if self.last_written is not None:
            late = t < self.last_written
            if late.any():
                self.n_late += int(late.sum())
                self.late.extend(t[late][:MAX_LISTED].tolist())
                t, v = t[~late], v[:, ~late]
        prev = np.r_[np.int64(-1) if self.last_written is None else self.last_written, t[:-1]]
        dup = t == prev
        if dup.any():
            self.n_dup += int(dup.sum())
            self.duplicates.extend(t[dup][:MAX_LISTED].tolist())
            t, v = t[~dup], v[:, ~dup]
        if not final and len(t) > REORDER_WINDOW:
            cut = len(t) - REORDER_WINDOW
            self.carry_t, self.carry_v = t[cut:], v[:, cut:]
            t, v = t[:cut], v[:, :cut]
        elif not final:
            self.carry_t, self.carry_v = t, v
            return
        else:
            self.carry_t, self.carry_v = t[:0], v[:, :0]
        if len(t):
            self._write(t, v)

    def _write(self, t: np.ndarray, v: np.ndarray) -> None:
        n = len(t)
        arrays = {}
        for f, m in self.lay.arrays.items():
            # float[n, width] views of the column-major block (columns contiguous): no row copies
            w = ARRAY_WIDTH[f]
            idx = [self.pos[m[e]] for e in range(w)] if len(m) == w else []
            if idx and idx == list(range(idx[0], idx[0] + w)):  # adjacent columns: a view
                arrays[f] = v[idx[0]:idx[0] + w].T
                continue
            a = np.full((w, n), np.nan) if not idx else np.empty((w, n))
            for e, c in m.items():
                a[e] = v[self.pos[c]]
            arrays[f] = a.T
        kins, bad = arm_kinematics(t, arrays, self.present, ori_order=self.ori_order,
                                   notes=self.notes if not self.written else None)
        if not self.written:
            self.rate_est = mean_rate(t)
        for arm, kin in kins.items():
            topic = Topic.kinematics(arm)
            self.out.submit(self.w.write_kinematics, topic, kin,
                            arm_metadata(arm, self.rate_est, self.path.name))
            self.counts[topic] = self.counts.get(topic, 0) + len(kin)
        self.out.submit(self.w.start_sync)  # the block's bytes reach the disk while the next is made
        for arm, b in bad.items():
            if b.any():
                self.bad_ori[arm] += int(b.sum())
                self.bad_ori_at[arm].extend(t[b][:MAX_LISTED].tolist())
        if "seg_label" in self.lay.scalars:
            ids = v[self.pos[self.lay.scalars["seg_label"]]].astype(np.int64)
            prev = np.r_[np.int64(-999) if self.last_label is None else self.last_label, ids[:-1]]
            ch = ids != prev
            self.label_t.append(t[ch])
            self.label_id.append(ids[ch])
            self.last_label = int(ids[-1])
        if self.first_t is None:
            self.first_t = int(t[0])
        self.last_written = int(t[-1])
        self.prev_dt = int(np.median(np.diff(t))) if n > 1 else getattr(self, "prev_dt", 1_000_000)
        self.written += n

    def _s(self, x: int | str) -> str:
        """A row's time as seconds from the first sample (a row without a valid time: its row)."""
        return x if isinstance(x, str) else listed_s([x], self.first_t if self.first_t is not None else x)

    def finish(self) -> None:
        """Record the repairs; times in their messages are seconds from the first sample."""
        p, lay = self.path, self.lay
        t0 = self.first_t if self.first_t is not None else 0
        if self.n_nan:
            self.repairs.add("dropped_nan_rows", f"{p}",
                             f"dropped {self.n_nan} rows with an empty, NaN, infinite or non-numeric "
                             f"cell, or one beyond +-{MAX_ABS_VALUE:g}, in a used column (expected finite "
                             f"numbers) at {listed([self._s(x) for x in self.nan_at])}")
            self._drop("NaN/empty cells", self.n_nan)
        if self.n_back:
            self.repairs.add("sorted_timestamps", f"{p} ({lay.time_name})",
                             f"{self.n_back} timestamps go backwards (first at {listed_s(self.backwards, t0)}); "
                             f"rows sorted by time (expected increasing)")
        if self.n_late:
            self.repairs.add("dropped_late_rows", f"{p} ({lay.time_name})",
                             f"dropped {self.n_late} rows more than {REORDER_WINDOW} rows out of order "
                             f"(at {listed_s(self.late, t0)})")
            self._drop("out of order", self.n_late)
        if self.n_dup:
            self.repairs.add("dropped_duplicate_stamps", f"{p} ({lay.time_name})",
                             f"dropped {self.n_dup} rows whose timestamp repeats the previous one "
                             f"(at {listed_s(self.duplicates, t0)}); the first row of each stamp is kept")
            self._drop("duplicated stamps", self.n_dup)
        for arm in ARMS:
            if self.bad_ori[arm]:
                self.repairs.add("non_orthonormal_rotation", f"{p} field.ori ({arm} arm)",
                                 f"{self.bad_ori[arm]} rotation matrices are not orthonormal "
                                 f"(|R R^T - I| > 0.05 or det <= 0) at {listed_s(self.bad_ori_at[arm], t0)}; "
                                 f"projected onto the nearest rotation")


def _arrow_read(path: Path, lay: RavenLayout, block_size: int, null_values: list[str],
                invalid: list[str], encoding: str = "utf8") -> Any:
    import pyarrow as pa
    import pyarrow.csv as pcsv

    ncol = len(lay.names)
    colnames = [f"c{i}" for i in range(ncol)]
    types = {f"c{c}": pa.float64() for c in lay.used}
    types[f"c{lay.time_col}"] = pa.int64()

    def on_invalid(row: Any) -> str:
        invalid.append(f"{row.actual_columns} columns (expected {row.expected_columns}): "
                       f"{row.text[:80]!r}")
        return "skip"

    # cells to drop that are not ASCII (bytes that are not UTF-8) are matched in a latin-1 reading
    enc = "latin-1" if any(not v.isascii() for v in null_values) else encoding
    return pcsv.open_csv(
        path,
        read_options=pcsv.ReadOptions(column_names=colnames, skip_rows=1, block_size=block_size,
                                      encoding=enc),
        parse_options=pcsv.ParseOptions(invalid_row_handler=on_invalid, newlines_in_values=False),
        convert_options=pcsv.ConvertOptions(
            column_types=types, include_columns=[f"c{c}" for c in lay.used],
            null_values=["", "nan", "NaN", "-nan", "NAN", *null_values], strings_can_be_null=True,
            quoted_strings_can_be_null=True))


def _negative_time(path: Path, lay: RavenLayout, t_ns: int) -> None:
    """Raise the error for a negative time, naming its line (found by a slow scan)."""
    line = None
    with open(path, newline="", errors="replace") as f:
        rd = _csv_rows(path, f)
        next(rd, None)
        for ln, row in enumerate(rd, start=2):
            if len(row) > lay.time_col and row[lay.time_col].strip() == str(t_ns):
                line = ln
                break
    where = f"line {line}" if line is not None else "a data row"
    raise BadInputError(f"{path}: {where}: {lay.time_name} = {t_ns} ns is negative; expected a time in "
                        f"ns since the Unix epoch (>= 0)")


def _locate_bad_cells(path: Path, lay: RavenLayout, limit: int = MAX_LISTED) -> tuple[list[str], set[str]]:
    """Slow path after Arrow refused a cell: find the lines with non-numeric used cells."""
    used = lay.used
    found: list[str] = []
    tokens: set[str] = set()
    # latin-1 maps every byte to one character: a cell with bytes that are not UTF-8 keeps its
    # exact bytes, so the retry (read as latin-1, see _arrow_read) can match it as a null value
    with open(path, newline="", encoding="latin-1") as f:
        rd = _csv_rows(path, f)
        next(rd, None)
        for ln, row in enumerate(rd, start=2):
            if len(row) != len(lay.names):
                continue
            for c in used:
                s = row[c].strip()
                if s and not _isnum(s) and s.lower() not in ("nan", "-nan"):
                    tokens.add(row[c])
                    if len(found) < limit:
                        found.append(f"line {ln} column {c + 1} ({lay.names[c]}): {s!r}")
    return found, tokens


def _line_numbers(path: Path, ncol: int, limit: int = MAX_LISTED) -> tuple[list[int], int]:
    """1-based line numbers of rows whose column count differs from the header (slow path)."""
    lines: list[int] = []
    n = 0
    with open(path, "rb") as f:
        next(f, None)
        for ln, line in enumerate(f, start=2):
            if line.count(b",") != ncol - 1 and line.strip():
                n += 1
                if len(lines) < limit:
                    lines.append(ln)
    return lines, n


def convert_raven_csv(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
                      time_source: str = "stamp", runlevels: tuple[int, ...] | None = DEFAULT_RUNLEVELS,
                      strict: bool = False, force: bool = False, ori_order: str = "row",
                      video: str | os.PathLike[str] | None = None,
                      frame_times: str | os.PathLike[str] | None = None,
                      video_start_ns: int | None = None, video_fps: float | None = None,
                      camera: str = "endoscope", jpeg_quality: int = 90,
                      block_size: int = 1 << 20, block_rows: int = 32768,
                      **_: Any) -> ConversionReport:
    """Convert one Raven CSV (and optionally its video) to ``dst`` (.mcap).

    ``time_source``: "stamp" (``field.hdr.stamp``, falling back to ``%time``) or "receive"
    (``%time``). ``runlevels``: rows kept (default 2 and 3; None keeps all).
    """
    import pyarrow as pa

    src = Path(src)
    if not src.is_file():
        raise BadInputError(f"{src}: no such file")
    if video_fps is not None and not (np.isfinite(video_fps) and video_fps > 0):
        raise BadInputError(f"--video-fps {video_fps}: expected a frame rate > 0 frames/s")
    if video_start_ns is not None and int(video_start_ns) < 0:
        raise BadInputError(f"--video-start-ns {video_start_ns}: negative; expected ns since the Unix epoch")
    names = read_header(src)
    lay = layout(src, names, time_source)
    _check_stamps(src, lay)
    _sniff_summary(src, lay)
    sha = {str(src): hash_in_background(src)}  # overlaps the parse
    null_extra: list[str] = []
    bad_cells: list[str] = []
    encoding = "utf8"
    for attempt in (0, 1, 2):
        repairs = Repairs(strict=strict)
        invalid: list[str] = []
        undecodable: list[BaseException] = []  # malformed rows pyarrow cannot show (not UTF-8)
        if bad_cells:
            repairs.add("non_numeric_cells", str(src),
                        f"non-numeric cells where numbers are expected: {listed(bad_cells)}; "
                        f"their rows are dropped")
        hook = sys.unraisablehook
        sys.unraisablehook = undecodable.append  # type: ignore[assignment]
        try:
            with LogWriter(dst, overwrite=force) as w:
                st = _Stream(w, src, lay, set(runlevels) if runlevels is not None else None,
                             repairs, ori_order)
                try:
                    _stream_file(st, src, lay, names, block_size, block_rows, null_extra, invalid,
                                 repairs, strict, encoding)
                finally:
                    st.out.close(quiet=True)  # before LogWriter closes or aborts the file
                st.out.raise_error()
                st.finish()
                if st.written == 0:
                    raise EmptyDataError(
                        f"{src}: no rows left to convert ({st.rows_in} data rows read; dropped: "
                        + (", ".join(f"{v} {k}" for k, v in st.dropped.items()) or "none") + ")")
                report = _finish(w, src, dst, lay, st, repairs, runlevels, video, frame_times,
                                 video_start_ns, video_fps, camera, jpeg_quality, sha)
            return report
        except pa.ArrowInvalid as err:
            found, tokens = _locate_bad_cells(src, lay)
            if not found and undecodable and encoding == "utf8" and attempt < 2:
                encoding = "latin-1"  # retry: a malformed row that is not UTF-8 is dropped like the others
                continue
            if not found:
                raise BadInputError(f"{src}: cannot parse: {err}") from None
            if strict or bad_cells or attempt == 2:
                raise BadInputError(f"{src}: non-numeric cells where numbers are expected: "
                                    f"{listed(found)}") from None
            bad_cells = found
            null_extra = sorted(tokens)  # retry: those cells become NaN, their rows get dropped
        finally:
            sys.unraisablehook = hook
    raise BadInputError(f"{src}: cannot parse (non-numeric cells and rows that are not UTF-8)")


def _prefetch(reader: Any, transform: Any = None, depth: int = 8) -> Any:
    """Iterate Arrow batches parsed in a background thread (Arrow releases the GIL), so parsing
    overlaps the numpy work and compression of the previous block. Errors are re-raised here."""
    import queue
    import threading

    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def run() -> None:
        try:
            for b in reader:
                if transform is not None:
                    b = transform(b)
                while not stop.is_set():
                    try:
                        q.put(b, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as err:  # handed to the consumer
            q.put(err)

    th = threading.Thread(target=run, name="ctxlog-csv-parse", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        th.join(timeout=5)


def _stream_file(st: _Stream, src: Path, lay: RavenLayout, names: list[str], block_size: int,
                 block_rows: int, null_extra: list[str], invalid: list[str], repairs: Repairs,
                 strict: bool, encoding: str = "utf8") -> None:
    tname = f"c{lay.time_col}"
    data_names = [f"c{c}" for c in lay.data_cols]
    reader = _prefetch(_arrow_read(src, lay, block_size, null_extra, invalid, encoding),
                       lambda b: _batch_arrays(b, tname, data_names))
    buf: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    nbuf = 0
    for arrs in reader:
        buf.append(arrs)
        nbuf += len(arrs[0])
        if nbuf >= block_rows:
            _feed(st, buf)
            buf, nbuf = [], 0
        if invalid and strict:
            break
    if buf:
        _feed(st, buf)
    if invalid:
        lines, n_inv = _line_numbers(src, len(names))
        repairs.add("dropped_malformed_rows", f"{src} line {listed(lines)}",
                    f"dropped {n_inv} rows with the wrong number of columns or cut short "
                    f"(expected {len(names)} columns like the header; e.g. {invalid[0]})")
        st._drop("malformed rows", n_inv)
    _feed_final(st)


def _batch_arrays(batch: Any, tname: str, data_names: list[str]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Arrow record batch -> (t int64[n], t valid bool[n], float64[data columns, n]); runs
    in the parse thread. ``data_names`` are the used columns other than the time column, in
    file order. Column-major, so each row of the matrix is one column of the file; Arrow copies
    them in one call (``to_tensor``, null -> NaN)."""
    tcol = batch.column(tname)
    if tcol.null_count:
        t_valid = ~np.asarray(tcol.is_null().to_numpy(zero_copy_only=False), bool)
        t = np.asarray(tcol.fill_null(0).to_numpy(zero_copy_only=False), np.int64)
    else:  # np.asarray is a zero-copy view (to_numpy(zero_copy_only=False) costs ~0.4 ms a call)
        t_valid = np.ones(batch.num_rows, bool)
        t = np.array(np.asarray(tcol), np.int64)
    # (n, k) Fortran-ordered tensor -> its transpose, a C-contiguous (k, n) view (to_tensor's
    # null_to_nan / row_major need pyarrow >= 16; rerun-sdk 0.41 requires >= 18)
    v = np.asarray(batch.select(data_names).to_tensor(null_to_nan=True, row_major=False)).T
    return t, t_valid, v


def _feed(st: _Stream, buf: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
    st.feed(np.concatenate([b[0] for b in buf]), np.concatenate([b[1] for b in buf]),
            [b[2] for b in buf])


def _feed_final(st: _Stream) -> None:
    st.feed(np.zeros(0, np.int64), np.zeros(0, bool), [], final=True)


def _finish(w: LogWriter, src: Path, dst: Any, lay: RavenLayout, st: _Stream, repairs: Repairs,
            runlevels: Any, video: Any, frame_times: Any, video_start_ns: Any, video_fps: Any,
            camera: str, jpeg_quality: int, sha: Any = None) -> ConversionReport:
    rate = 0.0
    if st.written > 1:
        assert st.first_t is not None and st.last_written is not None  # set with the first block written
        rate = st.written / max((st.last_written - st.first_t) / 1e9, 1e-9)
    report = ConversionReport("raven-csv", [str(src)], str(dst), start_ns=st.first_t or 0,
                              end_ns=st.last_written or 0)
    report.rows.update(st.counts)
    for topic in st.counts:
        report.rate_hz[topic] = (st.counts[topic] - 1) / max(report.duration_s, 1e-9)
    if st.label_t:
        lt = np.concatenate(st.label_t)
        li = np.concatenate(st.label_id)
        assert st.last_written is not None  # labels are collected with the blocks written
        end = st.last_written + getattr(st, "prev_dt", 1_000_000)
        labels = Labels(np.r_[lt, end], np.r_[li, -1], dict(SUBTASK_NAMES))
        w.write_labels(Topic.LABEL_SUBTASK, labels, kind="subtask",
                       metadata={"source": "field.seg_label", "task": "debridement"})
        report.rows[Topic.LABEL_SUBTASK] = len(labels.ids)
    sources: list[Any] = [src]
    if video is not None:
        from .video import add_video

        n, vt = add_video(w, video, camera=camera, frame_times=frame_times, start_ns=video_start_ns,
                          fps=video_fps, jpeg_quality=jpeg_quality, repairs=repairs)
        report.rows[Topic.camera(camera)] = n
        report.rate_hz[Topic.camera(camera)] = mean_rate(vt)
        if len(vt) and st.first_t is not None and (vt[-1] < st.first_t or vt[0] > st.last_written):
            off = (int(vt[0]) - int(st.first_t)) / 1e9
            report.notes.append(f"warning: the video's frame times ({video}) do not overlap the kinematics: "
                                f"the first frame is {off:+.3f} s ({off / 86400:+.1f} days) from the first "
                                f"sample; check --frame-times / --video-start-ns (ns since the Unix epoch)")
        sources.append(video)
        if frame_times is not None:
            sources.append(frame_times)
    report.notes.extend(lay.notes + st.notes)
    if lay.ignored:
        report.notes.append(f"ignored columns: {listed(lay.ignored)}")
    report.dropped = st.dropped
    report.repairs = repairs.items
    write_provenance(w, "raven-csv", sources, converter="raven", original_units=ORIGINAL_UNITS,
                     original_rates_hz={"kinematics": round(rate, 3)}, file_infos=sha, robot="raven2",
                     time_source=lay.time_name, csv_variant=lay.variant,
                     runlevels_kept=None if runlevels is None else list(runlevels),
                     rows_read=st.rows_in, rows_written=st.written, dropped=st.dropped,
                     notes=report.notes)
    repairs.write(w)
    return report
