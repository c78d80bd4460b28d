"""A simulated recorder: replays a log into a growing MCAP file at its own rate.

Used by the follow-mode tests, ``bench/monitor.py`` and ``make demo``: the messages of a
finished log are written in log-time order through the ``mcap`` writer (chunked, zstd, as
``ros2 bag record -s mcap`` or the mcap writer writes them), paced so that a message reaches the
file when its log time has elapsed (``speed`` times faster), with every write going straight
to the OS. It can stop as a crash does (in the middle of a chunk, no footer), or rotate the
file (finish it, rename it to ``FILE.1.mcap``, go on in a new ``FILE``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from ..errors import InputError
from ..log import Topic

DEFAULT_CHUNK_SIZE = 64 * 1024  # bytes of messages per chunk (mcap's writer default is 1 MiB)


class _Sink:
    """An unbuffered file that notes when each write reached the OS (and can stop mid-write)."""

    def __init__(self, path: Path) -> None:
        self.f = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by the recorder
        self.pos = 0
        self.cut = False

    def write(self, b: bytes) -> int:
        if self.cut:
            return len(b)
        if getattr(self, "crash", False):
            self.f.write(bytes(b[: max(1, len(b) // 2)]))  # the recorder dies inside this record
            self.cut = True
            return len(b)
        n = self.f.write(b) or 0
        self.pos += n
        return len(b)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        return None

    def close(self) -> None:
        self.f.close()


@dataclass
class Flush:
    """A write that put messages on disk: wall clock (``time.time_ns``), the file, its size
    after the write, and the largest log time written before it (ns)."""

    wall_ns: int
    file: str
    size: int
    log_ns: int


@dataclass
class ReplayReport:
    messages: int = 0
    flushes: list[Flush] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    crashed: bool = False


def replay_growing(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, speed: float = 1.0,
                   chunk_size: int = DEFAULT_CHUNK_SIZE, topics: list[str] | None = None,
                   crash_at_ns: int | None = None, rotate_at_ns: int | None = None,
                   on_flush: Callable[[Flush], None] | None = None) -> ReplayReport:
    """Write the messages of ``src`` (all, or ``topics``) into ``dst`` as a recorder would.

    ``crash_at_ns`` (log time): the recorder dies there, half-way through writing its next
    record (no footer). ``rotate_at_ns``: the file is finished there, renamed to
    ``<stem>.1<suffix>`` and a new ``dst`` begun (channels registered again). Times ns."""
    src, dst = Path(src), Path(dst)
    rep = ReplayReport()
    with open(src, "rb") as f:
        try:
            r = make_reader(f)
            summary = r.get_summary()
            msgs = list(r.iter_messages(topics=topics, log_time_order=True))
        except Exception as err:  # the mcap reader raises many types for a bad file
            raise InputError(f"{src}: cannot replay it ({type(err).__name__}: {err}); expected a finished MCAP") from err
    if summary is None or not msgs:
        raise InputError(f"{src}: no summary or no messages to replay")

    def start(path: Path) -> tuple[_Sink, Writer, dict[int, int]]:
        sink = _Sink(path)
        w = Writer(sink, chunk_size=chunk_size, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
        w.start(profile="ctxlog", library="ctxlog replay")
        sids = {k: w.register_schema(s.name, s.encoding, s.data) for k, s in summary.schemas.items()}
        cids = {k: w.register_channel(c.topic, c.message_encoding, sids.get(c.schema_id, 0), c.metadata)
                for k, c in summary.channels.items()}
        rep.files.append(str(path))
        return sink, w, cids

    sink, w, cids = start(dst)
    t0 = msgs[0][2].log_time
    wall0 = time.monotonic()
    rotated = False
    for _, ch, m in msgs:
        if crash_at_ns is not None and m.log_time >= crash_at_ns:
            sink.crash = True  # type: ignore[attr-defined]
            w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
            w.finish()  # goes nowhere after the cut: the file ends inside a record
            sink.close()
            rep.crashed = True
            return rep
        if rotate_at_ns is not None and not rotated and m.log_time >= rotate_at_ns:
            w.finish()
            sink.close()
            os.replace(dst, dst.with_name(f"{dst.stem}.1{dst.suffix}"))
            rep.files[-1] = str(dst.with_name(f"{dst.stem}.1{dst.suffix}"))
            sink, w, cids = start(dst)
            rotated = True
        due = wall0 + (m.log_time - t0) / 1e9 / speed
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        before = sink.pos
        w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        rep.messages += 1
        if sink.pos != before:
            fl = Flush(time.time_ns(), str(dst), sink.pos, m.log_time)
            rep.flushes.append(fl)
            if on_flush:
                on_flush(fl)
    w.finish()
    sink.close()
    rep.flushes.append(Flush(time.time_ns(), str(dst), sink.pos, msgs[-1][2].log_time))
    return rep


__all__ = ["DEFAULT_CHUNK_SIZE", "Flush", "ReplayReport", "replay_growing"]


def main(argv: list[str] | None = None) -> int:
    """``python -m ctxlog.live.recorder SRC DST [--speed S] [--chunk-kib K]``: replay SRC into DST."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m ctxlog.live.recorder", description=replay_growing.__doc__)
    ap.add_argument("src", type=Path, help="finished log to replay (never modified)")
    ap.add_argument("dst", type=Path, help="growing MCAP to write")
    ap.add_argument("--speed", type=float, default=1.0, help="times the log's own rate (default 1)")
    ap.add_argument("--chunk-kib", type=int, default=DEFAULT_CHUNK_SIZE // 1024, help="chunk size (KiB)")
    ap.add_argument("--kinematics-only", action="store_true", help="only the /kinematics/ channels")
    a = ap.parse_args(argv)
    topics = [Topic.KIN_LEFT, Topic.KIN_RIGHT] if a.kinematics_only else None
    try:
        rep = replay_growing(a.src, a.dst, speed=a.speed, chunk_size=a.chunk_kib * 1024, topics=topics)
    except InputError as err:
        print(f"error: {err}")
        return 3
    print(f"recorder: {rep.messages} messages written to {a.dst} in {len(rep.flushes)} writes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
