"""`ctxlog info`: per-channel statistics, clock sanity and kinematics/video alignment."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .names import Meta, Topic
from .reader import ChunkCheck, LogReader
from .schemas import IMAGE_SCHEMA, KINEMATICS_SCHEMA

Y2000_NS = 946_684_800 * 10**9


@dataclass
class ChannelStats:
    topic: str
    schema: str
    count: int
    rate_hz: float
    start_ns: int
    end_ns: int
    duration_s: float
    largest_gap_s: float
    largest_gap_at_ns: int
    before_2000: int
    non_monotonic: int
    duplicated: int
    units: str = ""


@dataclass
class LogInfo:
    path: str
    size_bytes: int
    profile: str
    library: str
    start_ns: int
    end_ns: int
    channels: list[ChannelStats]
    alignment: list[dict[str, Any]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    chunks: ChunkCheck | None = None  # None: chunks not verified (verify=False)

    @property
    def damaged(self) -> bool:
        """True when a chunk failed its CRC, decompression or record check."""
        return bool(self.chunks and self.chunks.damaged)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)



def _rel(t_ns: int, start_ns: int) -> str:
    """A time as the info table shows it: seconds from the log's first message."""
    return f"{(int(t_ns) - int(start_ns)) / 1e9:.3f} s"

def channel_stats(topic: str, schema: str, t: np.ndarray, units: str = "") -> ChannelStats:
    """Statistics of one channel's log times (int64 ns, file order)."""
    n = len(t)
    if n == 0:
        return ChannelStats(topic, schema, 0, 0.0, 0, 0, 0.0, 0.0, 0, 0, 0, 0, units)
    d = np.diff(t)
    s = np.sort(t)
    ds = np.diff(s)
    gi = int(np.argmax(ds)) if n > 1 else 0
    start, end = int(s[0]), int(s[-1])
    dur = (end - start) / 1e9
    return ChannelStats(
        topic=topic, schema=schema, count=n,
        rate_hz=(n - 1) / dur if dur > 0 else 0.0, start_ns=start, end_ns=end, duration_s=dur,
        largest_gap_s=float(ds[gi]) / 1e9 if n > 1 else 0.0,
        largest_gap_at_ns=int(s[gi]) if n > 1 else start,
        before_2000=int((t < Y2000_NS).sum()), non_monotonic=int((d < 0).sum()),
        duplicated=int((ds == 0).sum()), units=units)


def inspect_log(path: str | os.PathLike[str], *, verify: bool = True) -> LogInfo:
    """Report on a log from its summary and message indexes (no payload decoding).

    With ``verify`` (default) every chunk is also decompressed and CRC-checked (nothing is
    decoded or kept): damaged chunks are listed in ``chunks.damaged`` and in the warnings, and
    chunks written without a CRC (stored CRC 0) are counted, as damage in them is undetectable.
    """
    path = Path(path)
    with LogReader(path) as r:
        profile, library = r.header()
        stats: list[ChannelStats] = []
        times: dict[str, np.ndarray] = {}
        for ch in r.channels():
            t = r.message_times(ch.topic)
            times[ch.topic] = t
            stats.append(channel_stats(ch.topic, ch.schema, t, ch.metadata.get("units", "")))
        info = LogInfo(str(path), path.stat().st_size, profile, library,
                       r.start_ns, r.end_ns, stats, metadata=r.metadata(),
                       attachments=sorted(r.attachments()), chunks=r.verify_chunks() if verify else None)
        kin = [c.topic for c in stats if c.schema == KINEMATICS_SCHEMA and c.count]
        cams = [c.topic for c in stats if c.schema == IMAGE_SCHEMA and c.count]
        for cam in cams:
            for k in kin:
                info.alignment.append(alignment(k, times[k], cam, times[cam]))
    if info.chunks is not None:
        for d in info.chunks.damaged:
            info.warnings.append(f"damaged chunk at byte offset {d.offset} ({', '.join(d.topics) or 'no channel'}; "
                                 f"{d.messages} messages, {_rel(d.start_ns, info.start_ns)}.."
                                 f"{_rel(d.end_ns, info.start_ns)}): {d.reason}; "
                                 f"`ctxlog recover` keeps the intact chunks")
        if info.chunks.crc_not_computed:
            info.warnings.append(f"{info.chunks.crc_not_computed} of {info.chunks.chunks} chunks carry no CRC "
                                 f"(stored CRC 0 = not computed): damage inside them cannot be detected")
    for c in stats:
        if c.before_2000:
            info.warnings.append(f"{c.topic}: {c.before_2000} timestamps before 2000-01-01 (clock not set?)")
        if c.non_monotonic:
            info.warnings.append(f"{c.topic}: {c.non_monotonic} timestamps go backwards")
        if c.duplicated:
            info.warnings.append(f"{c.topic}: {c.duplicated} duplicated timestamps")
        # analysis channels (/ctxlog/...) are written per event, not per period: no gap to report
        if (c.count > 10 and c.rate_hz > 0 and c.largest_gap_s > 10.0 / c.rate_hz
                and not c.topic.startswith(Topic.ANALYSIS_PREFIX)):
            info.warnings.append(f"{c.topic}: gap of {c.largest_gap_s:.3f} s "
                                 f"(>{10} sample periods) at {_rel(c.largest_gap_at_ns, info.start_ns)}")
    for a in info.alignment:
        if abs(a["start_offset_s"]) > 0.5 or abs(a["end_offset_s"]) > 0.5:
            info.warnings.append(f"{a['video']} vs {a['kinematics']}: video starts "
                                 f"{a['start_offset_s']:+.3f} s / ends {a['end_offset_s']:+.3f} s "
                                 f"from kinematics")
    if Meta.REPAIRS in info.metadata:
        info.warnings.append(f"converter repairs recorded: {info.metadata[Meta.REPAIRS].get('summary', '')}")
    return info


def alignment(kin_topic: str, tk: np.ndarray, cam_topic: str, tv: np.ndarray) -> dict[str, Any]:
    """How video frames sit on the kinematics clock (seconds)."""
    tk = np.sort(tk)
    tv = np.sort(tv)
    i = np.clip(np.searchsorted(tk, tv), 1, len(tk) - 1) if len(tk) > 1 else np.zeros(len(tv), int)
    nearest = np.minimum(np.abs(tv - tk[i - 1]), np.abs(tv - tk[i])) if len(tk) > 1 else np.abs(tv - tk[0])
    inside = (tv >= tk[0]) & (tv <= tk[-1])
    return {"kinematics": kin_topic, "video": cam_topic,
            "start_offset_s": (int(tv[0]) - int(tk[0])) / 1e9,
            "end_offset_s": (int(tv[-1]) - int(tk[-1])) / 1e9,
            "frames_inside_kinematics": int(inside.sum()), "frames": len(tv),
            "median_nearest_sample_s": float(np.median(nearest)) / 1e9 if len(tv) else 0.0,
            "max_nearest_sample_s": float(nearest.max()) / 1e9 if len(tv) else 0.0}
