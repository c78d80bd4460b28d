"""Shared pieces of the converters: report, repairs, provenance, rotations, timelines.

Units: positions m, angles rad, timestamps int64 ns since the Unix epoch.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import warnings
from collections.abc import Iterable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ctxlog import __version__
from ctxlog.errors import RepairWarning
from ctxlog.log import LogWriter, Meta

from .errors import StrictModeError

CONVERTER_VERSION = "1"
MAX_LISTED = 10  # places listed per repair kind before "... and N more"


@dataclass
class Repairs:
    """Repairs a converter made to its input; with ``strict`` the first one raises instead."""

    strict: bool = False
    items: list[dict[str, str]] = field(default_factory=list)

    def add(self, kind: str, where: str, detail: str) -> None:
        """Record one repair (``where``: file and line/timestamp; ``detail``: what was done)."""
        if self.strict:
            raise StrictModeError(f"{where}: {detail} (refused by --strict)")
        self.items.append({"kind": kind, "where": where, "detail": detail})
        warnings.warn(f"{where}: {detail}", RepairWarning, stacklevel=2)

    def __bool__(self) -> bool:
        return bool(self.items)

    def summary(self) -> str:
        kinds: dict[str, int] = {}
        for it in self.items:
            kinds[it["kind"]] = kinds.get(it["kind"], 0) + 1
        return "; ".join(f"{k} x{v}" if v > 1 else k for k, v in kinds.items())

    def write(self, w: LogWriter) -> None:
        if self.items:
            w.add_metadata(Meta.REPAIRS, {"summary": self.summary(), "repairs": self.items})


@dataclass
class ConversionReport:
    """What one conversion did (the CLI prints :meth:`summary`)."""

    format: str
    sources: list[str]
    output: str
    rows: dict[str, int] = field(default_factory=dict)  # topic -> messages written
    rate_hz: dict[str, float] = field(default_factory=dict)  # topic -> mean rate
    dropped: dict[str, int] = field(default_factory=dict)  # reason -> rows dropped
    repairs: list[dict[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0
    parts: list[ConversionReport] = field(default_factory=list)  # JIGSAWS folder: one per trial

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def summary(self) -> str:
        if self.parts:
            n = sum(sum(p.rows.values()) for p in self.parts)
            return f"{len(self.parts)} trials -> {self.output} ({n} messages)"
        chans = ", ".join(f"{t} {n}" + (f" @ {self.rate_hz[t]:.1f} Hz" if t in self.rate_hz else "")
                          for t, n in self.rows.items())
        out = [f"{self.format}: {', '.join(self.sources)} -> {self.output} "
               f"({self.duration_s:.3f} s): {chans}"]
        if self.dropped:
            out.append("dropped: " + ", ".join(f"{v} {k}" for k, v in self.dropped.items()))
        if self.repairs:
            out.append(f"repairs ({len(self.repairs)}): " + "; ".join(
                f"{r['where']}: {r['detail']}" for r in self.repairs[:MAX_LISTED]))
        out.extend(f"note: {n}" for n in self.notes)
        return "\n".join(out)

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


def file_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """{path, sha256, bytes} of a source file (read in 1 MiB blocks, never modified)."""
    p = Path(path)
    h = hashlib.sha256()
    with open(p, "rb") as f:
        while blk := f.read(1 << 20):
            h.update(blk)
    return {"path": str(p), "sha256": h.hexdigest(), "bytes": p.stat().st_size}


def hash_in_background(path: str | os.PathLike[str]) -> Future[dict[str, Any]]:
    """Start :func:`file_info` of ``path`` in a daemon thread and return its future: sha256
    releases the GIL on 1 MiB blocks, so hashing overlaps a conversion reading the same file.
    Hand the future to :func:`write_provenance` (``file_infos``)."""
    fut: Future[dict[str, Any]] = Future()

    def run() -> None:
        try:
            fut.set_result(file_info(path))
        except BaseException as err:  # re-raised by .result()
            fut.set_exception(err)

    threading.Thread(target=run, name="ctxlog-sha256", daemon=True).start()
    return fut


def source_files(paths: Iterable[str | os.PathLike[str]],
                 known: Mapping[str, Future[dict[str, Any]]] | None = None) -> list[dict[str, Any]]:
    out = []
    for p in paths:
        p = Path(p)
        if known and str(p) in known:
            out.append(known[str(p)].result())
        elif p.is_dir():
            out.extend(file_info(q) for q in sorted(p.rglob("*")) if q.is_file())
        else:
            out.append(file_info(p))
    return out


def write_provenance(w: LogWriter, source_format: str, sources: Iterable[str | os.PathLike[str]],
                     *, converter: str, original_units: Mapping[str, str],
                     original_rates_hz: Mapping[str, float],
                     file_infos: Mapping[str, Future[dict[str, Any]]] | None = None,
                     **extra: Any) -> None:
    """The ``ctxlog.provenance`` metadata record (docs/log-format.md). ``file_infos``: sources
    already being hashed (:func:`hash_in_background`), by ``str(path)``."""
    rec: dict[str, Any] = {
        "source_format": source_format, "source_files": source_files(sources, file_infos),
        "original_units": dict(original_units), "original_rates_hz": dict(original_rates_hz),
        "converter": f"converters.{converter}/{CONVERTER_VERSION}", "ctxlog_version": __version__}
    rec.update({k: v for k, v in extra.items() if v is not None})
    w.add_metadata(Meta.PROVENANCE, rec)


def listed(items: list[Any], n: int = MAX_LISTED) -> str:
    """'a, b, c ... and 7 more' for messages."""
    s = ", ".join(str(i) for i in items[:n])
    return s + (f" ... and {len(items) - n} more" if len(items) > n else "")


def listed_s(times_ns: list[int], t0_ns: int, n: int = MAX_LISTED) -> str:
    """Times (int ns) as seconds from ``t0_ns`` (the first sample), listed for messages:
    '1.250 s, 3.002 s ... and 7 more', the format `ctxlog info` prints times in."""
    return listed([f"{(int(t) - int(t0_ns)) / 1e9:.3f} s" for t in times_ns], n)


def row_ranges(rows: np.ndarray) -> str:
    """Sorted ints -> '10-5617, 5620' (1-based line/row numbers, for messages)."""
    rows = np.asarray(rows, np.int64)
    if len(rows) == 0:
        return ""
    brk = np.flatnonzero(np.diff(rows) != 1)
    starts = np.r_[rows[0], rows[brk + 1]]
    ends = np.r_[rows[brk], rows[-1]]
    parts = [f"{a}-{b}" if a != b else f"{a}" for a, b in zip(starts.tolist(), ends.tolist(), strict=True)]
    return listed(parts)


# --------------------------------------------------------------------------------------------
# Rotations


def orthonormality_error(R: np.ndarray) -> np.ndarray:
    """max |R R^T - I| per matrix (float64[n]); also invariant to transposition."""
    m = [[R[:, i, j] for j in range(3)] for i in range(3)]
    return _ortho_err_cols(m)


def _ortho_err_cols(m: list[list[np.ndarray]]) -> np.ndarray:
    """max |R R^T - I| from the 9 element columns m[i][j] (float64[n] each), no (n, 3, 3) temps."""
    r0, r1, r2 = m

    def dot(a: list[np.ndarray], b: list[np.ndarray]) -> np.ndarray:
        s = a[0] * b[0]
        s += a[1] * b[1]
        s += a[2] * b[2]
        return s

    err = np.abs(dot(r0, r0) - 1.0)
    for a, b, one in ((r1, r1, 1.0), (r2, r2, 1.0), (r0, r1, 0.0), (r0, r2, 0.0), (r1, r2, 0.0)):
        d = dot(a, b)
        if one:
            d -= one
        np.maximum(err, np.abs(d, out=d), out=err)
    return err


def determinants(R: np.ndarray) -> np.ndarray:
    """det of each 3x3 matrix: r0 . (r1 x r2), vectorized."""
    return _det_cols([[R[:, i, j] for j in range(3)] for i in range(3)])


def _det_cols(m: list[list[np.ndarray]]) -> np.ndarray:
    (a, b, c), (d, e, f), (g, h, i) = m
    return a * (e * i - f * h) + b * (f * g - d * i) + c * (d * h - e * g)


def quaternions_from_rotations(R: np.ndarray) -> np.ndarray:
    """float[n, 3, 3] rotation matrices -> unit quaternions float[n, 4] (x, y, z, w), w >= 0.

    Shepperd's method, vectorized (no per-matrix Python work); for exact rotations it equals
    scipy's ``Rotation.from_matrix(R).as_quat()`` up to sign.
    """
    return _quat_cols([[R[:, i, j] for j in range(3)] for i in range(3)])


def _quat_cols(m: list[list[np.ndarray]]) -> np.ndarray:
    """Shepperd's method on the 9 element columns m[i][j] (float64[n] each) -> float[n, 4]."""
    m00, m11, m22 = m[0][0], m[1][1], m[2][2]
    tr = m00 + m11 + m22
    d21, d02, d10 = m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]
    with np.errstate(invalid="ignore", divide="ignore"):
        k0 = (tr >= m00) & (tr >= m11) & (tr >= m22)
        if k0.all():  # the trace is largest everywhere
            r = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0  # r = 4 * w
            x, y, z, w = d21 / r, d02 / r, d10 / r, r / 4
        else:  # every case on every row (cheaper than gathers), then pick per row: the same
            # numbers as argmax([tr, m00, m11, m22]) with its first-maximum tie rule
            k1 = ~k0 & (m00 >= m11) & (m00 >= m22)
            k2 = ~k0 & ~k1 & (m11 >= m22)
            s01, s02, s12 = m[0][1] + m[1][0], m[0][2] + m[2][0], m[1][2] + m[2][1]
            r0 = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0  # r = 4 * (largest component)
            r1 = np.sqrt(np.maximum(1.0 + (m00 - m11 - m22), 1e-300)) * 2.0
            r2 = np.sqrt(np.maximum(1.0 + (m11 - m00 - m22), 1e-300)) * 2.0
            r3 = np.sqrt(np.maximum(1.0 + (m22 - m00 - m11), 1e-300)) * 2.0
            sel = np.where
            x = sel(k0, d21 / r0, sel(k1, r1 / 4, sel(k2, s01 / r2, s02 / r3)))
            y = sel(k0, d02 / r0, sel(k1, s01 / r1, sel(k2, r2 / 4, s12 / r3)))
            z = sel(k0, d10 / r0, sel(k1, s02 / r1, sel(k2, s12 / r2, r3 / 4)))
            w = sel(k0, r0 / 4, sel(k1, d21 / r1, sel(k2, d02 / r2, d10 / r3)))
    # normalized and w >= 0 column by column: an (n, 4) array's row norm and broadcast division
    # cost several times more; the sum is np.linalg.norm's, in its order (the same bits)
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    w = w / norm
    flip = np.where(w < 0, w.dtype.type(-1), w.dtype.type(1))  # NaN rows stay as they are; w's dtype
    return np.column_stack([x / norm * flip, y / norm * flip, z / norm * flip, w * flip])


def matrices_to_quaternions(flat9: np.ndarray, order: str = "row") -> tuple[np.ndarray, np.ndarray]:
    """float[n, 9] rotation matrices -> (unit quaternions float[n, 4] (x, y, z, w), bad mask).

    ``order`` says how the 9 numbers are laid out: "row" (r11 r12 r13 r21 ...) or "col".
    Orthonormality (|R R^T - I| < 0.05 and det > 0) is the same for both orders (R^T is
    orthonormal iff R is), so it cannot pick the order; it flags corrupt rows. Rows slightly off
    (> 1e-4) are projected onto the nearest rotation (SVD) first; NaN rows give NaN.

    Works on the 9 element columns (contiguous when ``flat9`` is column-major, e.g. a transposed
    (9, n) block), so the common case (all rows finite and orthonormal) makes no per-row copies.
    """
    f = np.asarray(flat9, np.float64).reshape(-1, 9)
    n = f.shape[0]
    cols = f.T  # (9, n); rows contiguous when f is column-major
    if order == "col":
        m = [[cols[3 * j + i] for j in range(3)] for i in range(3)]
    else:
        m = [[cols[3 * i + j] for j in range(3)] for i in range(3)]
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(cols).all(axis=0)
        err = _ortho_err_cols(m)
        det = _det_cols(m)
        bad = ~finite | (err > 0.05) | (det <= 0)
        nondeg = np.abs(det) > 1e-9
        off = finite & (err > 1e-4) & nondeg
        ok = finite & nondeg
    if ok.all() and not off.any():
        return _quat_cols(m), bad
    q = np.full((n, 4), np.nan)
    R = f.reshape(-1, 3, 3)
    if order == "col":
        R = R.transpose(0, 2, 1)
    if off.any():  # project onto SO(3)
        u, _, vt = np.linalg.svd(R[off])
        dd = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= dd[:, None]
        R = R.copy()
        R[off] = u @ vt
    if ok.any():
        q[ok] = quaternions_from_rotations(R[ok])
    return q, bad


def dedupe_sort(t: np.ndarray) -> tuple[np.ndarray, int, int, list[int], list[int]]:
    """Order of rows that sorts ``t`` and drops duplicated stamps (keeps the first).

    Returns (index array, n_backwards, n_duplicates, first backward stamps, first duplicated stamps).
    """
    t = np.asarray(t, np.int64)
    back = np.flatnonzero(np.diff(t) < 0)
    order = np.argsort(t, kind="stable") if len(back) else np.arange(len(t))
    ts = t[order]
    dup = np.flatnonzero(np.diff(ts) == 0) + 1
    keep = np.ones(len(ts), bool)
    keep[dup] = False
    return (order[keep], len(back), len(dup), t[back + 1][:MAX_LISTED].tolist(),
            ts[dup][:MAX_LISTED].tolist())


def mean_rate(t: np.ndarray) -> float:
    t = np.asarray(t)
    return float((len(t) - 1) / ((t[-1] - t[0]) / 1e9)) if len(t) > 1 and t[-1] > t[0] else 0.0


def dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True)
