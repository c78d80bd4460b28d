"""Cut a time window out of a canonical log into a smaller, valid log (``ctxlog cut``).

The window is given as times (s from the log start, or absolute ns), as a subtask or gesture
(its labelled span) or as a violation with padding. The output keeps every channel (also those
with no message in the window), every attachment and metadata record, and adds a
``ctxlog.cut`` metadata record (source, window, what chose it). Chunks wholly inside the
window are copied as compressed bytes (:func:`ctxlog.log.rewrite.rewrite` with ``window``); only
the chunks at its two ends are re-packed.

What was in force at the window start stays readable: the last label of every label track
(``ctxlog.Label``) before the start is repeated at the start, and every ``foxglove.Event`` that
began before the start and is still going at it is kept (its message moved to the start, its
start/end times unchanged).
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError
from .names import Analysis, Meta, Topic, decoding_of
from .reader import LogReader
from .rewrite import rewrite
from .schemas import EVENT_SCHEMA, LABEL_SCHEMA, UNLABELLED, encode_label, readable_label

_ABS_NS_DIGITS = 16  # a bare integer with this many digits or more is an absolute time in ns
_TIME = re.compile(r"^\s*([-+]?\d+(?:\.\d*)?|[-+]?\.\d+)\s*(ns|us|ms|s|min)?\s*$")
_UNIT_NS = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000, "min": 60_000_000_000}


@dataclass
class CutWindow:
    """The window to keep: ``[start_ns, stop_ns)`` in ns since the Unix epoch, and why."""

    start_ns: int
    stop_ns: int
    reason: str  # e.g. "--start 10 --end 20", "subtask 'Moving up' (1st of 1)"


@dataclass
class CutReport:
    """What :func:`cut_log` wrote. Times ns since the epoch; ``*_s`` from the input's start."""

    input: str
    output: str
    start_ns: int
    stop_ns: int
    start_s: float
    stop_s: float
    reason: str
    channels: int
    messages: int
    messages_in: int
    chunks_copied: int
    chunks_repacked: int
    chunks_skipped: int
    carried: dict[str, int] = field(default_factory=dict)  # topic -> messages carried to the start
    attachments: int = 0
    size_bytes: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def parse_time(text: str, t0_ns: int, *, what: str = "time") -> int:
    """A time given on the command line -> ns since the epoch.

    ``12.5``, ``12.5s``, ``800ms``, ``2min``: from the log start (``t0_ns``). ``...ns`` or a bare
    integer of 16+ digits (``1700000000000000000``): an absolute time, ns since the Unix epoch
    (the log's own timestamps).
    """
    m = _TIME.match(text)
    if not m:
        raise InputError(f"{what} {text!r}: expected seconds from the log start (12.5, 12.5s, 800ms) "
                         "or an absolute time in ns since the Unix epoch (1700000000000000000ns)")
    num, unit = m.group(1), m.group(2)
    if unit == "ns" or (unit is None and num.lstrip("+-").isdigit() and len(num.lstrip("+-")) >= _ABS_NS_DIGITS):
        return int(num) if num.lstrip("+-").isdigit() else round(float(num))
    return t0_ns + round(float(num) * _UNIT_NS[unit or "s"])


def parse_duration(text: str, *, what: str = "--pad") -> int:
    """``2``, ``2s``, ``500ms`` -> ns (never negative)."""
    m = _TIME.match(text)
    if not m or float(m.group(1)) < 0:
        raise InputError(f"{what} {text!r}: expected a duration >= 0 such as 2, 2s or 500ms")
    return round(float(m.group(1)) * _UNIT_NS[m.group(2) or "s"])


def _ordinal(k: int) -> str:
    return f"{k}{'th' if 10 <= k % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(k % 10, 'th')}"


def window_from_times(r: LogReader, start: str | None, end: str | None) -> CutWindow:
    """``--start`` / ``--end`` (either may be missing: the log's start / end)."""
    t0, t1 = r.start_ns, r.end_ns
    a = parse_time(start, t0, what="--start") if start is not None else t0
    b = parse_time(end, t0, what="--end") + 1 if end is not None else t1 + 1  # --end is inclusive
    reason = " ".join(x for x in (f"--start {start}" if start else "", f"--end {end}" if end else "") if x)
    return CutWindow(a, b, reason or "whole log")


def window_from_label(r: LogReader, name: str, occurrence: int = 1) -> CutWindow:
    """The ``occurrence``-th span (1-based) of a subtask or gesture called ``name``.

    Looks in the ground truth (``/labels/subtask``, ``/labels/gesture``), then in ctxlog's offline
    segmentation (``/ctxlog/subtask``). ``name`` matches the label's name, its readable name
    ("G12 Reaching for needle with left hand") or the gesture code ("G12"), ignoring case.
    """
    want = name.strip().lower()
    tracks = [t for t in (Topic.LABEL_SUBTASK, Topic.LABEL_GESTURE, Analysis.SUBTASK) if r.has(t)]
    if not tracks:
        raise InputError(f"{r.path}: no label track (/labels/subtask, /labels/gesture or /ctxlog/subtask) "
                         f"to find {name!r} in")
    seen: dict[str, set[str]] = {}
    for topic in tracks:
        lb = r.labels(topic)
        spans = []
        for s, e, i in lb.spans():
            label = lb.names.get(i, str(i))
            full = readable_label(label, i)
            seen.setdefault(topic, set()).add(full)
            if want in (label.lower(), full.lower()):
                spans.append((s, e, full))
        if spans:
            if not 1 <= occurrence <= len(spans):
                raise InputError(f"{r.path}: {topic} has {len(spans)} span(s) of {spans[0][2]!r}; "
                                 f"--occurrence must be 1..{len(spans)}, got {occurrence}")
            s, e, full = spans[occurrence - 1]
            return CutWindow(s, e, f"{full!r} on {topic} ({_ordinal(occurrence)} of {len(spans)})")
    known = "; ".join(f"{t}: {', '.join(sorted(v))}" for t, v in seen.items())
    raise InputError(f"{r.path}: no subtask or gesture named {name!r} (names: {known or 'none'})")


def window_around_violation(r: LogReader, n: int, pad_ns: int, decoding: str = "offline") -> CutWindow:
    """The ``n``-th violation (1-based, by start time) found on ``decoding`` (offline or causal)
    on ``/ctxlog/violations``, with ``pad_ns`` before its start and after its end. Logs annotated
    before the key ``decoding`` name it ``path``: read as well."""
    if not r.has(Analysis.VIOLATIONS):
        raise InputError(f"{r.path}: no {Analysis.VIOLATIONS} channel; run `ctxlog annotate` first")
    viols = sorted((v for v in r.events(Analysis.VIOLATIONS) if decoding_of(v.metadata) == decoding),
                   key=lambda v: v.start_ns)
    if not viols:
        raise InputError(f"{r.path}: {Analysis.VIOLATIONS} holds no {decoding} violation")
    if not 1 <= n <= len(viols):
        raise InputError(f"{r.path}: --around {n}: the log has {len(viols)} {decoding} violation(s) "
                         f"(1..{len(viols)})")
    v = viols[n - 1]
    md = v.metadata
    what = f"{md.get('arm', '?')} {md.get('parameter', '?')} {md.get('bound', '?')}"
    return CutWindow(max(r.start_ns, v.start_ns - pad_ns), min(r.end_ns + 1, v.end_ns + 1 + pad_ns),
                     f"{decoding} violation {n} of {len(viols)} ({what}) +- {pad_ns / 1e9:g} s")


def cut_log(src: str | os.PathLike[str], dst: str | os.PathLike[str], window: CutWindow, *,
            overwrite: bool = False) -> CutReport:
    """Write the messages of ``src`` in ``window`` (plus what was in force at its start) to ``dst``.

    Raises:
        InputError: the window is empty or outside the log.
        OutputError (LogWriteError): ``dst`` exists (without ``overwrite``) or is the input.
    """
    from foxglove_schemas_protobuf.Event_pb2 import Event

    src, dst = Path(src), Path(dst)
    with LogReader(src) as r:
        t0, t1 = r.start_ns, r.end_ns
        lo, hi = max(window.start_ns, t0), min(window.stop_ns, t1 + 1)
        if hi <= lo:
            raise InputError(f"{src}: the window {(window.start_ns - t0) / 1e9:.3f} s .. "
                             f"{(window.stop_ns - t0) / 1e9:.3f} s ({window.reason}) holds no message of "
                             f"the log (0 s .. {(t1 - t0) / 1e9:.3f} s)")
        carry: dict[str, list[tuple[int, bytes]]] = {}
        for topic in r.topics_with_schema(LABEL_SCHEMA):
            lb = r.labels(topic)
            i = int((lb.t_ns < lo).sum()) - 1  # the label in force at lo
            if i >= 0 and not (lb.t_ns == lo).any() and lb.ids[i] != UNLABELLED:
                conf = None if lb.confidence is None else float(lb.confidence[i])  # NaN: none written
                carry[topic] = [(lo, encode_label(lo, int(lb.ids[i]), lb.names.get(int(lb.ids[i]), ""), conf))]
        for topic in r.topics_with_schema(EVENT_SCHEMA):
            kept = []
            for _, _, m in r.raw_messages([topic]):
                if m.log_time >= lo:
                    continue
                ev = Event.FromString(m.data)
                if ev.end_time.ToNanoseconds() >= lo:
                    kept.append((lo, bytes(m.data)))
            if kept:
                carry[topic] = kept
        n_in = sum(r.channel(t).count for t in r.topics)
        n_att = len(r.attachments())

    def first(w: Any) -> None:  # before the copied chunks: the file stays in time order
        for topic, msgs in carry.items():
            for t, data in msgs:
                w.add_message(topic, t, data)

    def add(w: Any) -> None:
        w.add_metadata(Meta.CUT, {"source": str(src), "start_ns": str(lo), "stop_ns": str(hi),
                                  "start_s": f"{(lo - t0) / 1e9:.9f}", "stop_s": f"{(hi - t0) / 1e9:.9f}",
                                  "reason": window.reason, "carried": ",".join(sorted(carry))})

    stats = rewrite(src, dst, add=add, first=first, overwrite=overwrite, window=(lo, hi),
                    drop_record=lambda name: name == Meta.CUT)
    with LogReader(dst) as out:
        n_out = sum(out.channel(t).count for t in out.topics)
        n_ch = len(out.topics)
    return CutReport(str(src), str(dst), lo, hi, (lo - t0) / 1e9, (hi - t0) / 1e9, window.reason, n_ch,
                     n_out, n_in, stats["chunks_copied"], stats["chunks_repacked"], stats["chunks_skipped"],
                     {t: len(m) for t, m in carry.items()}, n_att, dst.stat().st_size)


__all__ = ["CutReport", "CutWindow", "cut_log", "parse_duration", "parse_time", "window_around_violation",
           "window_from_label", "window_from_times"]
