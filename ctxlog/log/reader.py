"""LogReader: channel listing, numpy kinematics, lazy frames and time windows over an MCAP log.

Kinematics are read chunk by chunk: the chunk's message index gives every message's offset and
log time, so the messages of a channel are cut out of the decompressed chunk with one numpy
gather and decoded by their fixed layout (see :class:`ctxlog.log.schemas.KinLayout`). Only
messages that are not in that layout (written by another tool) are parsed one by one.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader, make_reader
from mcap.records import Attachment, ChunkIndex, Metadata
from mcap.summary import Summary

from .errors import (
    ChannelNotFoundError,
    DamagedChunkError,
    DamagedLogError,
    LogReadError,
    NotMcapError,
    SchemaMismatchError,
    TruncatedLogError,
)
from .lru import LRU
from .mcapio import (
    MCAP_MAGIC,
    MESSAGE_FIXED,
    MESSAGE_HEAD,
    ChunkFormatError,
    IndexFormatError,
    UnsupportedCompressionError,
    read_chunk,
    read_header,
    read_message_index,
    read_record_at,
    read_summary_section,
)
from .names import Topic
from .schemas import (
    EVENT_SCHEMA,
    IMAGE_SCHEMA,
    KINEMATICS_SCHEMA,
    LABEL_SCHEMA,
    LOG_SCHEMA,
    Kinematics,
    KinematicsPB,
    KinLayout,
    LabelPB,
    Labels,
    ScalarPB,
    decode_scalars,
    kinematics_from_messages,
)

# What the mcap library, protobuf and the decompressors raise on bytes that are not what they
# claim to be; the reader turns them into LogReadError subclasses that name file and offset.
_PARSE_ERRORS: tuple[type[BaseException], ...] = (McapError, struct.error, ValueError, EOFError,
                                                  zstandard.ZstdError, RuntimeError, KeyError,
                                                  IndexError, OverflowError, MemoryError)
_DECODE_ERRORS: tuple[type[BaseException], ...] = (ValueError, TypeError, RuntimeError, IndexError, KeyError)
_DECODE_ERRORS += (DecodeError,)  # protobuf's DecodeError is an Exception subclass of its own
_HEADER_ERRORS: tuple[type[BaseException], ...] = (*_PARSE_ERRORS, IndexFormatError)  # a header read
_CHUNK_CACHE = 4  # decompressed chunks kept (time-ordered reads of overlapping chunks revisit a few)

# Parsed summary sections by file identity and footer (see LogReader.open): one annotate
# opens its input five times, and the summary is parsed record by record in Python
# (~0.4 ms each time). Modification times are not used: they tick in milliseconds, and inode
# numbers are reused, so a rewritten file could look unchanged; the summary's CRC changes.
_SUMMARIES: LRU[tuple[int, int, int, bytes], Summary] = LRU(16)


@dataclass(frozen=True)
class ChunkDamage:
    """A chunk that failed its check: byte offset of the chunk record, its channels, what failed,
    and how many messages its message indexes list (with their log-time span in ns, 0 if unknown)."""

    offset: int
    topics: tuple[str, ...]
    reason: str
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"offset": self.offset, "topics": list(self.topics), "reason": self.reason,
                "messages": self.messages, "start_ns": self.start_ns, "end_ns": self.end_ns}


@dataclass
class ChunkCheck:
    """Every chunk of a log checked: how many, how many carry a CRC (0 = never computed, so
    damage inside them cannot be detected) and which are damaged."""

    chunks: int = 0
    crc_checked: int = 0
    crc_not_computed: int = 0
    damaged: list[ChunkDamage] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"chunks": self.chunks, "crc_checked": self.crc_checked,
                "crc_not_computed": self.crc_not_computed, "damaged": [d.to_dict() for d in self.damaged]}


@dataclass
class ChannelInfo:
    """One channel of a log, with counts and times in ns."""

    id: int
    topic: str
    schema: str
    encoding: str
    metadata: dict[str, str]
    count: int
    start_ns: int = 0
    end_ns: int = 0

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def rate_hz(self) -> float:
        """Mean rate: (count - 1) / duration."""
        return (self.count - 1) / self.duration_s if self.count > 1 and self.end_ns > self.start_ns else 0.0


@dataclass
class Frame:
    """A compressed video frame; :meth:`image` decodes it on demand (BGR uint8)."""

    t_ns: int
    data: bytes = field(repr=False)
    format: str = "jpeg"
    frame_id: str = ""

    def image(self, grayscale: bool = False) -> np.ndarray:
        import cv2

        flag = cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_COLOR
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), flag)
        if img is None:
            raise LogReadError(f"frame at t={self.t_ns} ns: cannot decode {self.format} data")
        return img


@dataclass
class EventRecord:
    """A ``foxglove.Event``: times in ns, end inclusive, metadata as a dict."""

    start_ns: int
    end_ns: int
    metadata: dict[str, str]


@dataclass
class LogRecord:
    t_ns: int
    level: int
    message: str
    name: str


def check_mcap(path: Path) -> None:
    """Raise NotMcapError / TruncatedLogError for files that are not complete MCAP files."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            if head != MCAP_MAGIC:
                raise NotMcapError(path, head)
            f.seek(max(0, size - 8))
            tail = f.read(8)
    except FileNotFoundError:
        raise LogReadError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogReadError(f"{path}: is a directory, expected an .mcap file") from None
    if size < 16 or tail != MCAP_MAGIC:
        raise TruncatedLogError(path, "the closing magic bytes are missing")


def _even_step(off: np.ndarray) -> int | None:
    """The spacing of offsets ``off`` when they are evenly spaced (and more than one), else None."""
    if len(off) < 2:
        return None
    step = int(off[1] - off[0])
    return step if (np.diff(off) == step).all() else None


def _record_lengths(buf: np.ndarray, off: np.ndarray, step: int | None) -> np.ndarray:
    """The length field of the Message records at byte offsets ``off`` of a chunk: a strided view
    when they are ``step`` bytes apart (:func:`_even_step`; what LogWriter writes), a gather
    otherwise."""
    n = len(off)
    if step is not None and step >= 9 and int(off[0]) + step * n <= len(buf):
        dt = np.dtype({"names": ["len"], "formats": ["<u8"], "offsets": [1], "itemsize": step})
        return np.ndarray((n,), dt, buffer=buf, offset=int(off[0]), strides=(step,))["len"]
    return np.ascontiguousarray(buf[off[:, None] + np.arange(1, 9)]).view("<u8").reshape(-1)


class LogReader:
    """Reads a canonical (or any indexed) MCAP log. Times are int ns; windows are [start, stop)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fh: BinaryIO | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self) -> LogReader:
        check_mcap(self.path)
        self._fh = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        # the mcap reader (it reads the magic here), for what the message indexes do not cover;
        # it parses the summary itself, only when asked
        self._reader = make_reader(self._fh, validate_crcs=True)
        try:
            summary = self._read_summary()
        except BaseException:
            self.close()
            raise
        self.summary: Summary = summary
        self._by_topic = {c.topic: c for c in summary.channels.values()}
        self._times: dict[int, np.ndarray] = {}
        self._index: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
        self._chunk_cache: LRU[int, bytes] = LRU(_CHUNK_CACHE)
        self._size = os.fstat(self.fh.fileno()).st_size
        self._unverified: set[int] = set()  # offsets of chunks read whose CRC was never computed
        return self

    def _read_summary(self) -> Summary:
        """The summary section, after comparing the footer's summary CRC-32 with its bytes (0 =
        not computed). Parsed summaries are kept by file identity (device, inode, size) and
        footer (where the summary starts and its CRC, which changes when a file is rewritten;
        modification times tick in milliseconds and inode numbers are reused).

        Raises:
            DamagedLogError: the summary section (the file's index) does not match its CRC.
            TruncatedLogError: no footer, no summary section, or one that does not parse.
        """
        f = self.fh
        st = os.fstat(f.fileno())
        try:
            sec = read_summary_section(f, st.st_size)
        except IndexFormatError as err:
            raise DamagedLogError(self.path, "footer", str(err)) from None
        if sec is None:
            raise TruncatedLogError(self.path, "summary unreadable: no footer record before the closing magic")
        crc = int(sec.footer.summary_crc)
        if crc != 0 and sec.start != 0:
            got = sec.crc()
            if got != crc:
                at = st.st_size - len(sec.footer_bytes) - len(MCAP_MAGIC)
                raise DamagedLogError(self.path, f"summary section (bytes {sec.start}..{at})",
                                      f"CRC mismatch: the footer says 0x{crc:08x}, the bytes give 0x{got:08x}")
        key = (st.st_dev, st.st_ino, st.st_size, sec.footer_bytes) if crc != 0 else None
        self._key = key
        summary = _SUMMARIES.get(key) if key is not None else None
        if summary is None:
            try:
                summary = sec.parse()
            except _PARSE_ERRORS as err:
                raise TruncatedLogError(self.path, f"summary unreadable: {type(err).__name__}: {err}") from err
            if summary is None:
                raise TruncatedLogError(self.path, "the file has no summary section")
            if key is not None:
                _SUMMARIES.put(key, summary)
        return summary

    @property
    def summary_key(self) -> tuple[int, int, int, bytes] | None:
        """What identifies this file's parsed summary in the cache: device, inode and size, and
        the footer record (where the summary starts and its CRC-32). None when the footer
        carries no CRC: then the summary is parsed at every open."""
        return self._key

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> LogReader:
        return self.open()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def fh(self) -> BinaryIO:
        if self._fh is None:
            raise LogReadError(f"{self.path}: reader is not open (use `with LogReader(...)`)")
        return self._fh

    @property
    def mcap(self) -> SeekingReader:
        """The underlying ``mcap`` reader, for anything not covered here."""
        return self._reader  # type: ignore[return-value]

    # -- listing -----------------------------------------------------------------------------

    @property
    def topics(self) -> list[str]:
        return sorted(self._by_topic)

    def has(self, topic: str) -> bool:
        return topic in self._by_topic

    def channel(self, topic: str) -> ChannelInfo:
        ch = self._channel(topic)
        t = self.message_times(topic)
        schema = self.summary.schemas.get(ch.schema_id)
        return ChannelInfo(ch.id, ch.topic, schema.name if schema else "", ch.message_encoding,
                           dict(ch.metadata), len(t),
                           int(t.min()) if len(t) else 0, int(t.max()) if len(t) else 0)

    def channels(self) -> list[ChannelInfo]:
        """Every channel with its message count, start and end (from the message indexes)."""
        return [self.channel(t) for t in self.topics]

    def topics_with_schema(self, schema: str, prefix: str = "") -> list[str]:
        out = []
        for topic, ch in sorted(self._by_topic.items()):
            s = self.summary.schemas.get(ch.schema_id)
            if s is not None and s.name == schema and topic.startswith(prefix):
                out.append(topic)
        return out

    def kinematics_topics(self) -> list[str]:
        return self.topics_with_schema(KINEMATICS_SCHEMA)

    def camera_topics(self) -> list[str]:
        return self.topics_with_schema(IMAGE_SCHEMA, Topic.CAMERA_PREFIX)

    @property
    def start_ns(self) -> int:
        st = self.summary.statistics
        return int(st.message_start_time) if st else 0

    @property
    def end_ns(self) -> int:
        st = self.summary.statistics
        return int(st.message_end_time) if st else 0

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a repeated name keeps the last record)."""
        return {m.name: dict(m.metadata) for m in self.metadata_records()}

    def attachments(self) -> dict[str, bytes]:
        return {a.name: a.data for a in self.attachment_records()}

    def metadata_records(self) -> list[Metadata]:
        """The ``mcap`` Metadata records in file order (by the summary's metadata indexes).

        Raises:
            DamagedLogError: a record (or its index) cannot be parsed.
        """
        return self._indexed_records(self.summary.metadata_indexes, Metadata, "metadata record")

    def attachment_records(self) -> list[Attachment]:
        """The ``mcap`` Attachment records in file order (by the summary's attachment indexes).

        Raises:
            DamagedLogError: a record (or its index) cannot be parsed.
        """
        return self._indexed_records(self.summary.attachment_indexes, Attachment, "attachment record")

    def _indexed_records(self, indexes: Sequence[Any], kind: type, what: str) -> list[Any]:
        out = []
        for ix in indexes:
            if not len(MCAP_MAGIC) <= ix.offset < self._size:
                raise DamagedLogError(self.path, what, f"its index points at byte {ix.offset}, outside "
                                      f"the file ({self._size} bytes)")
            try:
                rec = read_record_at(self.fh, ix.offset)
            except _PARSE_ERRORS as err:
                raise DamagedLogError(self.path, what, f"{type(err).__name__}: {err}") from None
            if not isinstance(rec, kind):
                raise DamagedLogError(self.path, what, f"expected {kind.__name__} at byte {ix.offset}, "
                                      f"found {type(rec).__name__}")
            out.append(rec)
        return out

    def header(self) -> tuple[str, str]:
        """The header record's (profile, library)."""
        try:
            h = read_header(self.fh)
        except _HEADER_ERRORS as err:
            raise DamagedLogError(self.path, "header record", f"{type(err).__name__}: {err}") from None
        return h.profile, h.library

    # -- message indexes ---------------------------------------------------------------------

    def _channel(self, topic: str) -> Any:
        ch = self._by_topic.get(topic)
        if ch is None:
            raise ChannelNotFoundError(self.path, topic, list(self._by_topic))
        return ch

    def _chunks_for(self, cid: int) -> list[ChunkIndex]:
        return [ci for ci in self.summary.chunk_indexes if cid in ci.message_index_offsets]

    def read_index(self, ci: ChunkIndex, cid: int) -> tuple[np.ndarray, np.ndarray]:
        """The message index of channel ``cid`` in chunk ``ci``: (log times int64 ns, byte
        offsets of the Message records in the decompressed chunk), in the index's order.

        Raises:
            LogReadError: the index is outside the file, not a message index, cut short, or
                points past its chunk.
        """
        at = ci.message_index_offsets[cid]
        chans = self.summary.channels
        topic = chans[cid].topic if cid in chans else f"channel {cid}"
        try:
            return read_message_index(self.fh, at, self._size, ci.uncompressed_size)
        except IndexFormatError as err:
            raise LogReadError(f"{self.path}: {topic}: message index of the chunk at byte offset "
                               f"{ci.chunk_start_offset}: {err}") from None

    def message_times(self, topic: str) -> np.ndarray:
        """Log times (int64 ns) of every message on ``topic``, in file order, without decoding.

        Falls back to iterating messages when the file has no message indexes.
        """
        ch = self._channel(topic)
        if ch.id not in self._times:
            chunks = self._chunks_for(ch.id)
            expected = self.summary.statistics.channel_message_counts.get(ch.id, 0) \
                if self.summary.statistics else None
            parts = [self.read_index(ci, ch.id)[0] for ci in chunks]
            t = np.concatenate(parts) if parts else np.zeros(0, np.int64)
            if expected is not None and len(t) != expected:
                t = np.array([m.log_time for _, _, m in
                              self._mcap_messages(topics=[topic], log_time_order=False)],
                             dtype=np.int64)
            self._times[ch.id] = t
        return self._times[ch.id]

    def _chunk_topics(self, ci: ChunkIndex) -> tuple[str, ...]:
        chans = self.summary.channels
        return tuple(sorted(chans[c].topic if c in chans else f"channel {c}" for c in ci.message_index_offsets))

    def _damaged(self, ci: ChunkIndex, reason: str) -> DamagedChunkError:
        return DamagedChunkError(self.path, ci.chunk_start_offset, self._chunk_topics(ci), reason)

    def chunk_data(self, ci: ChunkIndex) -> bytes:
        """The decompressed records of chunk ``ci``, after checking its CRC-32 (the last few
        chunks read are kept).

        Raises:
            DamagedChunkError: the chunk lies outside the file, is not a chunk record, does not
                decompress to its declared size, or its CRC does not match.
            LogReadError: the chunk is compressed with a method ctxlog does not read.
        """
        hit = self._chunk_cache.get(ci.chunk_start_offset)
        if hit is not None:
            return hit
        out = self._decompress(ci)
        self._chunk_cache.put(ci.chunk_start_offset, out)
        return out

    def _decompress(self, ci: ChunkIndex) -> bytes:
        """Read, decompress and CRC-check one chunk (see :meth:`chunk_data`); nothing cached."""
        try:
            out, checked = read_chunk(self.fh, ci, self._size)
        except UnsupportedCompressionError as err:
            raise LogReadError(f"{self.path}: chunk at byte offset {ci.chunk_start_offset}: {err}") from None
        except ChunkFormatError as err:
            raise self._damaged(ci, err.reason) from None
        if not checked:
            self._unverified.add(int(ci.chunk_start_offset))
        return out

    def verify_chunks(self) -> ChunkCheck:
        """Decompress and CRC-check every chunk (one at a time; nothing is kept).

        A chunk whose stored CRC is 0 was written without one: it is counted in
        ``crc_not_computed``, and damage inside it cannot be detected.
        """
        check = ChunkCheck()
        for ci in self.summary.chunk_indexes:
            check.chunks += 1
            try:
                self._decompress(ci)
            except DamagedChunkError as err:
                n, t0, t1 = 0, int(ci.message_start_time), int(ci.message_end_time)
                for cid in ci.message_index_offsets:
                    with contextlib.suppress(LogReadError):
                        n += len(self.read_index(ci, cid)[0])
                check.damaged.append(ChunkDamage(err.offset, err.topics, err.reason, n, t0, t1))
                continue
            if ci.chunk_start_offset in self._unverified:
                check.crc_not_computed += 1
            else:
                check.crc_checked += 1
        return check

    def message_index(self, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Where every message of ``topic`` lives, in log-time order (ties in file order):
        (log times int64 ns, chunk numbers into the summary's chunk indexes, byte offsets of the
        message records in the decompressed chunks). None when the file's message indexes do
        not account for every message of the channel (then only the ``mcap`` reader can read it).
        """
        ch = self._channel(topic)
        if ch.id not in self._index:
            cis = [(k, ci) for k, ci in enumerate(self.summary.chunk_indexes) if ch.id in ci.message_index_offsets]
            parts = [(self.read_index(ci, ch.id), k, ci.chunk_start_offset) for k, ci in cis]
            t = np.concatenate([p[0][0] for p in parts]) if parts else np.zeros(0, np.int64)
            off = np.concatenate([p[0][1] for p in parts]) if parts else np.zeros(0, np.int64)
            k = np.concatenate([np.full(len(p[0][0]), p[1]) for p in parts]) if parts else np.zeros(0, np.int64)
            pos = np.concatenate([np.full(len(p[0][0]), p[2]) for p in parts]) if parts else np.zeros(0, np.int64)
            expected = self.summary.statistics.channel_message_counts.get(ch.id, 0) \
                if self.summary.statistics else -1
            if len(t) != expected:
                self._index[ch.id] = None
            else:
                order = np.lexsort((off, pos, t))  # the mcap reader's log-time order
                self._index[ch.id] = (t[order], k[order].astype(np.int64), off[order])
        return self._index[ch.id]

    def payloads(self, topic: str, positions: Sequence[int] | np.ndarray) -> list[bytes]:
        """Payloads of the messages at ``positions`` of :meth:`message_index` (in that order),
        cut out of their decompressed chunks by the index: no record parsing, and only the
        chunks holding them are decompressed."""
        index = self.message_index(topic)
        if index is None:
            raise LogReadError(f"{self.path}: {topic}: the message index does not cover every message")
        _, chunk, off = index
        cid = self._channel(topic).id
        sel = np.asarray(positions, np.int64)
        out: list[bytes] = [b""] * len(sel)
        chunks = self.summary.chunk_indexes
        for j in np.argsort(chunk[sel], kind="stable").tolist():  # chunk by chunk
            i = int(sel[j])
            data = self.chunk_data(chunks[int(chunk[i])])
            o = int(off[i])
            op, length = struct.unpack_from("<BQ", data, o) if o >= 0 and o + 9 <= len(data) else (None, 0)
            ok = op == Opcode.MESSAGE and length >= MESSAGE_FIXED and o + 9 + length <= len(data)
            if ok and struct.unpack_from("<H", data, o + 9)[0] != cid:
                ok = False
            if ok and struct.unpack_from("<q", data, o + 15)[0] != int(index[0][i]):
                raise self._damaged(chunks[int(chunk[i])], f"{topic}: the message index gives t={int(index[0][i])} "
                                    f"ns for the record at offset {o}, which says otherwise")
            if not ok:
                raise LogReadError(f"{self.path}: {topic}: the message index points at offset {o} of the chunk "
                                   f"at {chunks[int(chunk[i])].chunk_start_offset}, where no message record is")
            out[j] = data[o + MESSAGE_HEAD:o + 9 + length]
        return out

    def _payload_iter(self, topic: str, start_ns: int | None, stop_ns: int | None,
                      batch: int = 256) -> Iterator[tuple[int, bytes]] | None:
        """(log time, payload) of ``topic`` in [start_ns, stop_ns) in log-time order, by the
        message index (None when it does not cover the channel)."""
        index = self.message_index(topic)
        if index is None:
            return None
        t = index[0]
        lo = 0 if start_ns is None else int(np.searchsorted(t, start_ns, "left"))
        hi = len(t) if stop_ns is None else int(np.searchsorted(t, stop_ns, "left"))

        def gen() -> Iterator[tuple[int, bytes]]:
            for s in range(lo, hi, batch):  # a batch at a time: memory stays bounded
                e = min(s + batch, hi)
                yield from zip(t[s:e].tolist(), self.payloads(topic, np.arange(s, e)), strict=True)

        return gen()

    def _fixed_rows(self, topic: str, start_ns: int | None, stop_ns: int | None
                    ) -> Iterator[tuple[ChunkIndex, np.ndarray, np.ndarray | None, list[bytes] | None]]:
        """Yield (chunk index, t_ns, rows uint8[n, L] or None, raw messages or None) per chunk of ``topic``.

        Rows are returned when every message of the chunk has the same size; otherwise the raw
        message bytes come back for per-message decoding.
        """
        ch = self._channel(topic)
        if ch.message_encoding != "protobuf":
            raise SchemaMismatchError(f"{self.path}: {topic} is encoded as {ch.message_encoding!r}, "
                                      f"expected protobuf")
        for ci in self._chunks_for(ch.id):
            if start_ns is not None and ci.message_end_time < start_ns:
                continue
            if stop_ns is not None and ci.message_start_time >= stop_ns:
                continue
            t, off = self.read_index(ci, ch.id)
            keep = np.ones(len(t), bool)
            if start_ns is not None:
                keep &= t >= start_ns
            if stop_ns is not None:
                keep &= t < stop_ns
            t, off = t[keep], off[keep]
            if len(t) == 0:
                continue
            buf = np.frombuffer(self.chunk_data(ci), np.uint8)
            # Message record: opcode(1) length(8) channel(2) sequence(4) log(8) publish(8) data
            step = _even_step(off)
            if int(off.max()) + MESSAGE_HEAD > len(buf):
                raise self._damaged(ci, f"{topic}: the message index points past the chunk's {len(buf)} bytes")
            lengths = _record_lengths(buf, off, step)
            cids = np.ascontiguousarray(buf[off[:, None] + np.arange(9, 11)]).view("<u2").reshape(-1)
            if ((buf[off] != Opcode.MESSAGE) | (lengths < MESSAGE_FIXED) | (lengths > len(buf) - off - 9)
                    | (cids != ch.id)).any():
                raise self._damaged(ci, f"{topic}: the message index points at bytes that are not "
                                    f"message records of this channel")
            # the index (outside the chunk, not covered by its CRC) must agree with the records' log times
            rec_t = np.ascontiguousarray(buf[off[:, None] + np.arange(15, 23)]).view("<i8").reshape(-1)
            if (rec_t != t).any():
                i = int(np.flatnonzero(rec_t != t)[0])
                raise self._damaged(ci, f"{topic}: the message index gives t={int(t[i])} ns for the record "
                                    f"at offset {int(off[i])}, which says t={int(rec_t[i])} ns")
            if (lengths == lengths[0]).all():
                dl = int(lengths[0]) - MESSAGE_FIXED
                rec = int(lengths[0]) + 9
                if step == rec:
                    # back-to-back records (what LogWriter writes): a strided view, no gather
                    rows = np.lib.stride_tricks.as_strided(buf[int(off[0]) + MESSAGE_HEAD:], (len(off), dl), (rec, 1),
                                                           writeable=False)
                else:
                    rows = buf[(off + MESSAGE_HEAD)[:, None] + np.arange(dl)]
                yield ci, t, rows, None
            else:
                raws = [bytes(buf[o + MESSAGE_HEAD:o + 9 + int(n)]) for o, n in zip(off, lengths, strict=True)]
                yield ci, t, None, raws

    # -- typed reads -------------------------------------------------------------------------

    def kinematics(self, topic: str, start_ns: int | None = None,
                   stop_ns: int | None = None) -> Kinematics:
        """All samples of a kinematics channel in [start_ns, stop_ns), sorted by time."""
        ch = self._channel(topic)
        schema = self.summary.schemas.get(ch.schema_id)
        if schema is None or schema.name != KINEMATICS_SCHEMA:
            raise SchemaMismatchError(f"{self.path}: {topic} carries "
                                      f"{schema.name if schema else 'no schema'}, expected {KINEMATICS_SCHEMA}")
        layout = KinLayout.from_channel_metadata(ch.metadata)
        parts: list[Kinematics] = []
        for ci, t, rows, raws in self._fixed_rows(topic, start_ns, stop_ns):
            if rows is not None and layout is not None and layout.matches(rows):
                parts.append(layout.decode(rows, t))
            else:
                try:
                    msgs = [KinematicsPB.FromString(r.tobytes() if isinstance(r, np.ndarray) else r)
                            for r in (raws if raws is not None else list(rows))]  # type: ignore[arg-type]
                    parts.append(kinematics_from_messages(msgs, t))
                except _DECODE_ERRORS as err:
                    raise self._damaged(ci, f"{topic}: a message is not a {KINEMATICS_SCHEMA} "
                                        f"({type(err).__name__}: {err})") from None
        kin = parts[0] if len(parts) == 1 else Kinematics.concatenate(parts)  # one chunk: no copy
        if len(kin) > 1 and (np.diff(kin.t_ns) < 0).any():
            kin = kin.select(np.argsort(kin.t_ns, kind="stable"))
        return kin

    def scalars(self, topic: str, start_ns: int | None = None,
                stop_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A ``ctxlog.Scalar`` series as (t_ns int64[n], values float64[n])."""
        ts, vs = [], []
        for ci, t, rows, raws in self._fixed_rows(topic, start_ns, stop_ns):
            v = decode_scalars(rows) if rows is not None else None
            if v is None:
                src = raws if raws is not None else [r.tobytes() for r in rows]  # type: ignore[union-attr]
                try:
                    v = np.array([ScalarPB.FromString(r).value for r in src])
                except _DECODE_ERRORS as err:
                    raise self._damaged(ci, f"{topic}: a message is not a ctxlog.Scalar "
                                        f"({type(err).__name__}: {err})") from None
            ts.append(t)
            vs.append(v)
        if not ts:
            return np.zeros(0, np.int64), np.zeros(0)
        t_all, v_all = np.concatenate(ts), np.concatenate(vs)
        order = np.argsort(t_all, kind="stable")
        return t_all[order], v_all[order]

    def _check_schema(self, topic: str, schema: str) -> None:
        ch = self._channel(topic)
        s = self.summary.schemas.get(ch.schema_id)
        if s is None or s.name != schema:
            raise SchemaMismatchError(f"{self.path}: {topic} carries {s.name if s else 'no schema'}, "
                                      f"expected {schema}")

    def _decoded(self, topic: str, schema: str, start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[tuple[int, Any]]:
        self._check_schema(topic, schema)
        cls: Any = {LABEL_SCHEMA: LabelPB}.get(schema)
        if cls is None:
            from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
            from foxglove_schemas_protobuf.Event_pb2 import Event
            from foxglove_schemas_protobuf.Log_pb2 import Log

            cls = {IMAGE_SCHEMA: CompressedImage, EVENT_SCHEMA: Event, LOG_SCHEMA: Log}[schema]
        fast = self._payload_iter(topic, start_ns, stop_ns)
        if fast is not None:
            for t, data in fast:
                yield t, self._parse(cls, data, topic, t)
            return
        # the window is applied here: mcap's own window arguments changed names in 1.6
        for _, _, m in self._mcap_messages(topics=[topic], log_time_order=True):
            if (start_ns is None or m.log_time >= start_ns) and (stop_ns is None or m.log_time < stop_ns):
                yield m.log_time, self._parse(cls, m.data, topic, m.log_time)

    def _parse(self, cls: Any, data: bytes, topic: str, t_ns: int) -> Any:
        try:
            return cls.FromString(data)
        except _DECODE_ERRORS as err:
            raise LogReadError(f"{self.path}: {topic}: the message at t={t_ns} ns is not a "
                               f"{cls.DESCRIPTOR.full_name} ({type(err).__name__}: {err})") from None

    def _mcap_messages(self, **kw: Any) -> Iterator[tuple[Any, Any, Any]]:
        """The mcap reader's ``iter_messages`` (chunk CRCs checked) with its errors as LogReadError."""
        try:
            yield from self._reader.iter_messages(**kw)
        except _PARSE_ERRORS as err:
            raise LogReadError(f"{self.path}: a record cannot be read ({type(err).__name__}: {err}); "
                               f"keep every intact chunk with: ctxlog recover {self.path} RECOVERED.mcap") from None

    def frames(self, topic: str, start_ns: int | None = None,
               stop_ns: int | None = None) -> Iterator[Frame]:
        """Video frames in time order, decoded only when :meth:`Frame.image` is called."""
        for t, img in self._decoded(topic, IMAGE_SCHEMA, start_ns, stop_ns):
            yield Frame(t, img.data, img.format, img.frame_id)

    def frames_at(self, topic: str, positions: Sequence[int] | np.ndarray) -> list[Frame]:
        """The frames at ``positions`` of :meth:`message_index` (random access by the index)."""
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        self._check_schema(topic, IMAGE_SCHEMA)
        index = self.message_index(topic)
        t = index[0] if index is not None else np.zeros(0, np.int64)
        out = []
        for i, data in zip(np.asarray(positions, np.int64).tolist(), self.payloads(topic, positions), strict=True):
            img = self._parse(CompressedImage, data, topic, int(t[i]))
            out.append(Frame(int(t[i]), img.data, img.format, img.frame_id))
        return out

    def labels(self, topic: str) -> Labels:
        """A label track (``ctxlog.Label`` state changes); ``confidence`` is filled (NaN where a
        message has none) when any message carries one."""
        ch = self._channel(topic)
        names = {int(k): v for k, v in json.loads(ch.metadata.get("names", "{}")).items()}
        ts, ids, conf = [], [], []
        for t, lb in self._decoded(topic, LABEL_SCHEMA):
            ts.append(t)
            ids.append(lb.id)
            conf.append(lb.confidence if lb.HasField("confidence") else np.nan)
            if lb.name:
                names.setdefault(int(lb.id), lb.name)
        c = np.array(conf, np.float64)
        return Labels(np.array(ts, np.int64), np.array(ids, np.int64), names,
                      c if np.isfinite(c).any() else None)

    def events(self, topic: str) -> list[EventRecord]:
        out = []
        for _, ev in self._decoded(topic, EVENT_SCHEMA):
            out.append(EventRecord(ev.start_time.ToNanoseconds(), ev.end_time.ToNanoseconds(),
                                   {kv.key: kv.value for kv in ev.metadata}))
        return out

    def logs(self, topic: str) -> list[LogRecord]:
        return [LogRecord(t, lg.level, lg.message, lg.name) for t, lg in self._decoded(topic, LOG_SCHEMA)]

    def raw_messages(self, topics: Sequence[str] | None = None) -> Iterator[tuple[Any, Any, Any]]:
        """(schema, channel, message) records in file order, payloads untouched."""
        yield from self._mcap_messages(topics=list(topics) if topics else None, log_time_order=False)
