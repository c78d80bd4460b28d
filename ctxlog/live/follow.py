"""Follow an MCAP file that a recorder is still writing, and run the :class:`Monitor` on it.

A recorder (``ros2 bag record -s mcap``, the mcap writer, ``ctxlog``'s own) appends records:
the header, schemas and channels, then chunks (and their message indexes), and only on a clean
stop the data end, summary and footer. :class:`McapTail` reads the file from where it stopped,
keeps only complete records (a chunk half written when the recorder stopped, or still being
written, waits for its last byte), decompresses the chunks and returns their messages.
:func:`follow` decodes the ``/kinematics/left|right`` messages, pairs the arms by time, feeds
the monitor and reports each alert; a file replaced under the same name (rotation) starts a
new recording. On exit the alerts are written as the ``/ctxlog/`` channels into
``FILE.annotated.mcap`` (:mod:`ctxlog.live.record`).
"""

from __future__ import annotations

import io
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from ..errors import InputError
from ..log import Kinematics, Topic
from ..log.mcapio import MCAP_MAGIC
from ..log.schemas import KINEMATICS_SCHEMA, KinematicsPB, KinLayout, kinematics_from_messages
from .monitor import Alert, Monitor

_KEEP = {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK}
_HEAD = struct.Struct("<BQ")
ARM_TOPICS = {Topic.kinematics(a): a for a in ("left", "right")}


class McapTail:
    """The complete records of a growing MCAP file, read incrementally.

    :meth:`poll` reads what was appended since the last call and returns the new messages
    (``(channel, message)``, chunks decompressed); ``ended`` turns true at the data end / footer
    (the recorder stopped cleanly). ``offset`` is the byte where the first incomplete record
    starts. A file that is not MCAP raises :class:`~ctxlog.errors.InputError` naming it.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.f = open(self.path, "rb")  # noqa: SIM115 - kept open while following
        self.ino = os.fstat(self.f.fileno()).st_ino
        self.offset = 0
        self.buf = b""
        self.ended = False
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunks = 0

    def close(self) -> None:
        self.f.close()

    def rotated(self) -> bool:
        """True when the path now names another file (renamed away and recreated) or a shorter one."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return False  # renamed away, not yet recreated: keep reading the old one
        return st.st_ino != self.ino or st.st_size < self.offset + len(self.buf)

    def poll(self) -> list[tuple[Channel, Message]]:
        new = self.f.read()
        if new:
            self.buf += new
        out: list[tuple[Channel, Message]] = []
        if self.offset == 0:
            if len(self.buf) < len(MCAP_MAGIC):
                return out
            if self.buf[:len(MCAP_MAGIC)] != MCAP_MAGIC:
                raise InputError(f"{self.path}: not an MCAP file (starts with {self.buf[:8]!r}, expected "
                                 f"{MCAP_MAGIC!r})")
            self.buf = self.buf[len(MCAP_MAGIC):]
            self.offset = len(MCAP_MAGIC)
        pos, keep = 0, []
        while not self.ended and len(self.buf) - pos >= _HEAD.size:
            op, length = _HEAD.unpack_from(self.buf, pos)
            end = pos + _HEAD.size + length
            if length > 1 << 34:
                raise InputError(f"{self.path}: record at byte {self.offset + pos} claims {length} bytes "
                                 "(a corrupt length field); expected an MCAP record")
            if end > len(self.buf):
                break  # incomplete: the recorder is still writing it (or stopped inside it)
            if op in _KEEP:
                keep.append(self.buf[pos:end])
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                self.ended = True
            pos = end
        self.buf = self.buf[pos:]
        self.offset += pos
        if keep:
            recs: list[Any] = []
            try:
                for k in keep:
                    body = ReadDataStream(io.BytesIO(k[_HEAD.size:]))
                    op = k[0]
                    if op == Opcode.CHUNK:
                        recs += breakup_chunk(Chunk.read(body), validate_crc=True)
                    elif op == Opcode.MESSAGE:  # an unchunked message: its length bounds the payload
                        recs.append(Message.read(body, len(k) - _HEAD.size))
                    elif op == Opcode.SCHEMA:
                        recs.append(Schema.read(body))
                    else:
                        recs.append(Channel.read(body))
            except (McapError, ValueError, struct.error, EOFError) as err:
                raise InputError(f"{self.path}: unreadable record before byte {self.offset}: "
                                 f"{type(err).__name__}: {err}") from err
            for r in recs:
                if isinstance(r, Schema):
                    self.schemas[r.id] = r
                elif isinstance(r, Channel):
                    self.channels[r.id] = r
                elif isinstance(r, Message):
                    ch = self.channels.get(r.channel_id)
                    if ch is not None:
                        out.append((ch, r))
            self.chunks += sum(1 for k in keep if k[0] == Opcode.CHUNK)
        return out


def decode_kinematics(ch: Channel, schema: Schema | None, msgs: list[Message], where: str) -> Kinematics:
    """The ``ctxlog.Kinematics`` messages of one channel as arrays (fixed layout, else protobuf)."""
    if schema is None or schema.name != KINEMATICS_SCHEMA:
        raise InputError(f"{where}: {ch.topic} carries {schema.name if schema else 'no schema'}, "
                         f"expected {KINEMATICS_SCHEMA}")
    t = np.array([m.log_time for m in msgs], np.int64)
    layout = KinLayout.from_channel_metadata(ch.metadata)
    if layout is not None and all(len(m.data) == layout.length for m in msgs):
        rows = np.frombuffer(b"".join(m.data for m in msgs), np.uint8).reshape(len(msgs), layout.length)
        if layout.matches(rows):
            return layout.decode(rows, t)
    return kinematics_from_messages([KinematicsPB.FromString(m.data) for m in msgs], t)


class ArmPairing:
    """Pairs the arms' samples by time: a sample is given to the monitor once every arm's
    channel has reached its time; an arm without a sample at that exact time holds its last one."""

    def __init__(self) -> None:
        self.pending: dict[str, list[Kinematics]] = {}
        self.last: dict[str, Kinematics] = {}

    def add(self, arm: str, kin: Kinematics) -> None:
        self.pending.setdefault(arm, []).append(kin)

    def take(self, final: bool = False) -> dict[str, Kinematics] | None:
        if not self.pending:
            return None
        arms = {a: Kinematics.concatenate(p) if len(p) > 1 else p[0] for a, p in self.pending.items() if p}
        if not arms:
            return None
        ref = "left" if "left" in self.pending else next(iter(self.pending))
        if ref not in arms:
            return None
        ends = [int(k.t_ns[-1]) for a, k in arms.items()] + [int(self.last[a].t_ns[-1]) for a in self.pending
                                                               if a not in arms and a in self.last]
        upto = int(arms[ref].t_ns[-1]) if final else min(ends)
        kr = arms[ref]
        n = int(np.searchsorted(kr.t_ns, upto, side="right"))
        if n == 0:
            return None
        t = kr.t_ns[:n]
        out = {ref: kr.select(slice(0, n))}
        self.pending[ref] = [kr.select(slice(n, None))] if n < len(kr) else []
        for a in self.pending:
            if a == ref:
                continue
            k = arms.get(a)
            hist = [self.last[a]] if a in self.last else []
            both = Kinematics.concatenate([*hist, k]) if k is not None and hist else (k if k is not None else
                                                                                      (hist[0] if hist else None))
            if both is None:
                return None if not final else {ref: out[ref]}
            j = np.clip(np.searchsorted(both.t_ns, t, side="right") - 1, 0, len(both) - 1)
            sel = both.select(j)
            sel.t_ns = t.copy()
            out[a] = sel
            m = int(np.searchsorted(both.t_ns, t[-1], side="right"))
            self.last[a] = both.select(slice(max(0, m - 1), m))
            rest = both.select(slice(m, None))
            self.pending[a] = [rest] if len(rest) else []
        self.last[ref] = out[ref].select(slice(n - 1, n))
        return out


@dataclass
class Recording:
    """One followed file and what the monitor found in it."""

    path: Path
    monitor: Monitor
    alerts: list[Alert] = field(default_factory=list)
    samples: int = 0
    chunks: int = 0
    ended: bool = False  # the recorder wrote its data end / footer
    source: Path | None = None  # where the bytes are (the path, or a copy of a rotated file)


def follow(path: str | os.PathLike[str], make_monitor: Callable[[], Monitor], *,
           on_alerts: Callable[[Recording, list[Alert]], None] | None = None,
           on_poll: Callable[[Recording], None] | None = None, wait: bool = True, poll_s: float = 0.002,
           idle_timeout_s: float | None = None, on_rotate: Callable[[Recording, McapTail], None] | None = None,
           should_stop: Callable[[], bool] | None = None, rotate_wait_s: float = 1.0,
           on_samples: Callable[[Recording, dict[str, Kinematics]], None] | None = None) -> Recording:
    """Follow ``path`` until its recorder ends it (data end / footer, and no next file within
    ``rotate_wait_s``), it stays the same size
    for ``idle_timeout_s`` (None: forever), ``should_stop()`` or Ctrl-C (KeyboardInterrupt
    propagates; the returned state is then in the exception's ``recording`` attribute).

    ``on_samples(rec, arms)`` sees each block of paired samples given to the monitor.
    ``wait=False`` reads what is there and returns (a finished or truncated file), and the file
    must exist; when following, a file not there yet is waited for (``idle_timeout_s`` at most). Each poll reads the appended bytes, then sleeps ``poll_s`` if nothing new came.
    ``on_rotate(old, tail)`` is called when the path is replaced, before the new file is followed;
    after a clean end the path is watched ``rotate_wait_s`` more for a split's next file."""
    path = Path(path)
    t_wait = time.monotonic()
    while not path.exists():  # following: the recorder may start after the monitor
        if not wait or (idle_timeout_s is not None and time.monotonic() - t_wait > idle_timeout_s):
            raise InputError(f"{path}: no such file (start the recorder, or pass the file it writes)")
        if should_stop is not None and should_stop():
            raise InputError(f"{path}: stopped before the file appeared")
        time.sleep(poll_s)
    tail = McapTail(path)
    rec = Recording(path, make_monitor(), source=path)
    pairing = ArmPairing()

    def feed(msgs: list[tuple[Channel, Message]]) -> None:
        by: dict[int, list[Message]] = {}
        for ch, m in msgs:
            if ch.topic in ARM_TOPICS:
                by.setdefault(ch.id, []).append(m)
        for cid, ms in by.items():
            ch = tail.channels[cid]
            ms.sort(key=lambda m: m.log_time)
            pairing.add(ARM_TOPICS[ch.topic], decode_kinematics(ch, tail.schemas.get(ch.schema_id), ms,
                                                                f"{path} (before byte {tail.offset})"))
        arms = pairing.take()
        if arms:
            alerts = rec.monitor.update(arms)
            rec.samples += len(next(iter(arms.values())))
            rec.alerts += alerts
            if on_samples:
                on_samples(rec, arms)
            if alerts and on_alerts:
                on_alerts(rec, alerts)
        rec.chunks = tail.chunks

    last_growth = time.monotonic()
    size = 0
    ended_at: float | None = None
    try:
        while True:
            feed(tail.poll())
            if on_poll:
                on_poll(rec)
            if not wait or (should_stop is not None and should_stop()):
                break
            if tail.ended:  # a clean stop, or a split: a new file under the same name soon
                if ended_at is None:
                    ended_at = time.monotonic()
                if time.monotonic() - ended_at > rotate_wait_s:
                    break
            now_size = tail.offset + len(tail.buf)
            if now_size != size:
                size, last_growth = now_size, time.monotonic()
                continue
            if tail.rotated():
                feed(tail.poll())  # the old file's last bytes
                _finish(rec, pairing, on_alerts)
                if on_rotate:
                    on_rotate(rec, tail)
                tail.close()
                tail = McapTail(path)
                rec = Recording(path, make_monitor(), source=path)
                pairing = ArmPairing()
                size, last_growth, ended_at = 0, time.monotonic(), None
                continue
            if idle_timeout_s is not None and time.monotonic() - last_growth > idle_timeout_s:
                break
            time.sleep(poll_s)
        rec.ended = tail.ended
        _finish(rec, pairing, on_alerts)
        return rec
    except KeyboardInterrupt as err:
        _finish(rec, pairing, on_alerts)
        err.recording = rec  # type: ignore[attr-defined]
        raise
    finally:
        tail.close()


def _finish(rec: Recording, pairing: ArmPairing, on_alerts: Callable[[Recording, list[Alert]], None] | None) -> None:
    if rec.monitor.finished:
        return
    arms = pairing.take(final=True)
    alerts: list[Alert] = []
    if arms:
        alerts += rec.monitor.update(arms)
        rec.samples += len(next(iter(arms.values())))
    alerts += rec.monitor.finish()
    rec.alerts += alerts
    if alerts and on_alerts:
        on_alerts(rec, alerts)


def copy_open_file(tail: McapTail, dst: Path) -> Path:
    """Copy the file ``tail`` has open (it may have been renamed or deleted since) to ``dst``."""
    part = dst.with_name(dst.name + ".part")
    with open(part, "wb") as out:
        tail.f.seek(0)
        while block := tail.f.read(1 << 20):
            out.write(block)
    os.replace(part, dst)
    return dst


__all__ = ["ArmPairing", "McapTail", "Recording", "copy_open_file", "decode_kinematics", "follow"]

