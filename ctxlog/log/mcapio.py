"""The MCAP byte layer that ctxlog writes and reads, in one place.

Records are the ``mcap.records`` classes and their opcodes ``mcap.opcode.Opcode``; this module
frames only what they do not cover as bytes ctxlog needs fast: Message records laid out with
numpy, a chunk record around bytes compressed elsewhere, message indexes read into arrays, and
the summary section read with one ``read``. :class:`McapWriter` writes the same bytes as
``mcap.writer.Writer`` (chunked, every index, schemas and channels repeated in the summary,
statistics, summary offsets, summary CRC) and also takes whole chunks built by the caller.
Nothing here touches a private name of the ``mcap`` package, so any mcap 1.x from 1.2 on serves
(pyproject gives the range; CI runs tests/log against its lowest version).

Sizes are bytes, offsets are byte offsets from the start of the file (or of a decompressed
chunk, for message offsets), times are int ns as stored (uint64 on disk).
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_HEAD = 1 + 8  # opcode, record length
MESSAGE_HEAD = RECORD_HEAD + 2 + 4 + 8 + 8  # + channel id, sequence, log time, publish time
MESSAGE_FIXED = MESSAGE_HEAD - RECORD_HEAD  # a Message record's length without its data
CHUNK_HEAD = RECORD_HEAD + 8 + 8 + 8 + 4 + 4  # + start, end, uncompressed size, CRC, compression length
FOOTER_RECORD = RECORD_HEAD + 8 + 8 + 4  # + summary start, summary offset start, summary CRC
FOOTER_AT_END = FOOTER_RECORD + len(MCAP_MAGIC)  # where the footer starts, counted from the end
COMPRESSIONS = ("zstd", "lz4", "")  # chunk compressions read and written ("" = stored)
_OP_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)  # a plain int: compared once per message index read


class ChunkFormatError(ValueError):
    """A chunk record that is not what its index says; ``reason`` says what failed."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class UnsupportedCompressionError(ChunkFormatError):
    """A chunk compressed with a method ctxlog does not read (not damage: another writer)."""


class IndexFormatError(ValueError):
    """A message index record that is not where, or not what, the chunk index says."""


# -- framing --------------------------------------------------------------------------------------


def record_head(op: int, length: int) -> bytes:
    """The 9 bytes that open every record: opcode and the length of what follows."""
    return struct.pack("<BQ", op, length)


def unpack_record_head(buf: bytes | memoryview, pos: int = 0) -> tuple[int, int]:
    """(opcode, length) of the record at ``pos`` of ``buf``."""
    return struct.unpack_from("<BQ", buf, pos)  # type: ignore[return-value]


def message_head(channel_id: int, sequence: int, log_time: int, publish_time: int, data_len: int) -> bytes:
    """The 31 bytes of a Message record before its ``data_len`` payload bytes."""
    return struct.pack("<BQHIQQ", Opcode.MESSAGE, MESSAGE_FIXED + data_len, channel_id, sequence,
                       log_time, publish_time)


def message_head_dtype(record_len: int) -> np.dtype:
    """Structured view of one Message record's head (opcode, length, channel id, sequence,
    log/publish time) within a ``record_len``-byte record, for records laid out back to back."""
    return np.dtype({"names": ["op", "len", "cid", "seq", "log", "pub"],
                     "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
                     "offsets": [0, 1, 9, 11, 15, 23], "itemsize": record_len})


def encode_records(*records: Any) -> bytes:
    """``mcap.records`` objects serialised back to back (e.g. the Schema and Channel a chunk
    opens with)."""
    rb = RecordBuilder()
    for rec in records:
        rec.write(rb)
    return rb.end()


def chunk_head(start_ns: int, end_ns: int, uncompressed_size: int, crc: int, compression: str,
               data_len: int) -> bytes:
    """The Chunk record up to its ``data_len`` compressed bytes (which follow it in the file)."""
    cb = compression.encode()
    body_len = 8 + 8 + 8 + 4 + 4 + len(cb) + 8 + data_len
    return (record_head(Opcode.CHUNK, body_len)
            + struct.pack("<QQQII", start_ns, end_ns, uncompressed_size, crc, len(cb)) + cb
            + struct.pack("<Q", data_len))


def message_index_record(channel_id: int, t_ns: np.ndarray, offsets: np.ndarray) -> bytes:
    """A MessageIndex record: (log time, offset in the decompressed chunk) per message."""
    pairs = np.empty((len(t_ns), 2), "<u8")
    pairs[:, 0] = np.asarray(t_ns, np.int64).astype("<u8")
    pairs[:, 1] = offsets
    body = struct.pack("<HI", channel_id, pairs.nbytes) + pairs.tobytes()
    return record_head(Opcode.MESSAGE_INDEX, len(body)) + body


def compress(data: bytes | memoryview, compression: str) -> bytes:
    """A chunk payload compressed as ``mcap.writer.Writer`` does ("zstd" at level 3, "lz4"
    frame, "" stored)."""
    if compression == "zstd":
        return zstandard.compress(data)  # type: ignore[arg-type]
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress(bytes(data))  # type: ignore[no-any-return]
    if compression == "":
        return bytes(data)
    raise UnsupportedCompressionError(f"unsupported compression {compression!r}")


# -- reading: chunks and message indexes ----------------------------------------------------------


def chunk_payload(raw: bytes | memoryview, ci: ChunkIndex) -> tuple[bytes, bool]:
    """The decompressed records of the Chunk record ``raw`` (exactly ``ci.chunk_length`` bytes
    read at ``ci.chunk_start_offset``) and whether its CRC-32 was checked (False: the writer
    stored 0, "not computed").

    Raises:
        ChunkFormatError: not a chunk record, lengths that disagree with ``ci`` or run past the
            record, data that does not decompress to its size, or a CRC mismatch.
        UnsupportedCompressionError: a compression other than zstd, lz4 or none.
    """
    raw = memoryview(raw)  # slices below are views, not copies
    n = len(raw)
    if n < CHUNK_HEAD:
        raise ChunkFormatError(f"the chunk record is {n} bytes, shorter than its {CHUNK_HEAD}-byte head")
    op, length = unpack_record_head(raw)
    if op != Opcode.CHUNK:
        raise ChunkFormatError(f"no chunk record here (opcode 0x{op:02x})")
    if length + RECORD_HEAD != n:
        raise ChunkFormatError(f"the chunk record says {length + RECORD_HEAD} bytes, its index {n}")
    _, _, usize, crc, clen = struct.unpack_from("<QQQII", raw, RECORD_HEAD)
    pos = CHUNK_HEAD
    if pos + clen + 8 > n:
        raise ChunkFormatError(f"compression name of {clen} bytes runs past the chunk")
    try:
        comp = bytes(raw[pos:pos + clen]).decode()
    except UnicodeDecodeError:
        raise ChunkFormatError("the compression name is not UTF-8") from None
    pos += clen
    (dlen,) = struct.unpack_from("<Q", raw, pos)
    if pos + 8 + dlen > n:
        raise ChunkFormatError(f"compressed data of {dlen} bytes runs past the chunk")
    if usize != ci.uncompressed_size:
        raise ChunkFormatError(f"the chunk says {usize} uncompressed bytes, its index {ci.uncompressed_size}")
    data = raw[pos + 8:pos + 8 + dlen]
    if comp not in COMPRESSIONS:
        raise UnsupportedCompressionError(f"unsupported compression {comp!r}")
    try:
        if comp == "zstd":
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(bytes(data))
        else:
            out = bytes(data)
    except (zstandard.ZstdError, RuntimeError, ValueError, MemoryError) as err:
        raise ChunkFormatError(f"{comp} data does not decompress ({type(err).__name__}: {err})") from None
    if len(out) != usize:
        raise ChunkFormatError(f"decompresses to {len(out)} bytes, expected {usize}")
    if crc == 0:
        return out, False
    got = zlib.crc32(out)
    if got != crc:
        raise ChunkFormatError(f"CRC mismatch: stored 0x{crc:08x}, data gives 0x{got:08x}")
    return out, True


def read_chunk(f: BinaryIO, ci: ChunkIndex, file_size: int) -> tuple[bytes, bool]:
    """Read chunk ``ci`` from ``f`` and return :func:`chunk_payload` of it.

    Raises:
        ChunkFormatError: the index places the chunk outside the file's data, or as there.
    """
    at, n = int(ci.chunk_start_offset), int(ci.chunk_length)
    if at < len(MCAP_MAGIC) or n < CHUNK_HEAD or at + n > file_size:
        raise ChunkFormatError(f"the chunk index gives bytes {at}..{at + n}, outside the file's data "
                               f"({file_size} bytes)")
    f.seek(at)
    return chunk_payload(f.read(n), ci)


def read_message_index(f: BinaryIO, at: int, file_size: int, chunk_size: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The MessageIndex record at byte ``at``: (log times int64 ns, offsets int64 into the
    decompressed chunk of ``chunk_size`` bytes; 0 = not checked).

    Raises:
        IndexFormatError: outside the file, not a message index, cut short, or pointing past
            its chunk.
    """
    if not 0 <= at <= file_size - RECORD_HEAD:
        raise IndexFormatError(f"points at byte {at}, outside the file ({file_size} bytes)")
    f.seek(at)
    head = f.read(RECORD_HEAD)
    op, length = struct.unpack("<BQ", head) if len(head) == RECORD_HEAD else (None, 0)
    if op != _OP_MESSAGE_INDEX or length > file_size - at - RECORD_HEAD:
        raise IndexFormatError(f"bad message index at offset {at} (opcode {op}, length {length})")
    body = f.read(length)
    n_bytes = struct.unpack_from("<I", body, 2)[0] if len(body) >= 6 else -1
    if n_bytes < 0 or n_bytes % 16 or 6 + n_bytes > len(body):
        raise IndexFormatError(f"message index at offset {at} is cut short or malformed "
                               f"({len(body)} bytes, records of {n_bytes} bytes)")
    pairs = np.frombuffer(body, "<u8", count=n_bytes // 8, offset=6).reshape(-1, 2)
    off = pairs[:, 1]
    if len(off) and chunk_size and int(off.max()) >= chunk_size:
        raise IndexFormatError(f"message index at offset {at} points beyond its chunk "
                               f"({int(off.max())} >= {chunk_size} bytes)")
    return pairs[:, 0].astype(np.int64), off.astype(np.int64)


def iter_record_heads(data: bytes | memoryview, start: int = 0, stop: int | None = None
                      ) -> Iterator[tuple[int, int, int]]:
    """(opcode, offset, length) of each whole record in ``data[start:stop]`` (e.g. the records
    of a decompressed chunk); stops at a record that runs past ``stop``."""
    stop = len(data) if stop is None else stop
    pos = start
    while pos + RECORD_HEAD <= stop:
        op, length = unpack_record_head(data, pos)
        if pos + RECORD_HEAD + length > stop:
            return
        yield op, pos, length
        pos += RECORD_HEAD + length


# -- reading: header, footer, summary ----------------------------------------------------------


@dataclass(frozen=True)
class SummarySection:
    """The end of a file: its footer (bytes and parsed), and the summary bytes it points at."""

    footer: Footer
    footer_bytes: bytes
    start: int  # byte offset of the summary section (0: the file has none)
    data: bytes  # the summary section up to the footer

    def crc(self) -> int:
        """CRC-32 of the summary and the footer up to its CRC field, as the writer computes it."""
        return zlib.crc32(self.data + self.footer_bytes[:-4])

    def parse(self) -> Summary | None:
        """The summary's records as an ``mcap.summary.Summary`` (None when there is none).

        Raises what ``mcap``'s record parser raises on malformed bytes (McapError, struct.error,
        ...)."""
        if self.start == 0:
            return None
        stream = io.BytesIO(self.data + self.footer_bytes + MCAP_MAGIC)
        summary = Summary()
        for rec in StreamReader(stream, skip_magic=True).records:
            if isinstance(rec, Statistics):
                summary.statistics = rec
            elif isinstance(rec, Schema):
                summary.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                summary.channels[rec.id] = rec
            elif isinstance(rec, ChunkIndex):
                summary.chunk_indexes.append(rec)
            elif isinstance(rec, AttachmentIndex):
                summary.attachment_indexes.append(rec)
            elif isinstance(rec, MetadataIndex):
                summary.metadata_indexes.append(rec)
        return summary


def read_footer(f: BinaryIO, file_size: int) -> tuple[Footer, bytes] | None:
    """The Footer record before the closing magic (parsed, and its 29 bytes); None when the
    file is too short for one or another record stands there."""
    at = file_size - FOOTER_AT_END
    if at < len(MCAP_MAGIC):
        return None
    f.seek(at)
    raw = f.read(FOOTER_RECORD)
    if len(raw) != FOOTER_RECORD:
        return None
    op, length = unpack_record_head(raw)
    if op != Opcode.FOOTER or length != FOOTER_RECORD - RECORD_HEAD:
        return None
    start, offsets_start, crc = struct.unpack_from("<QQI", raw, RECORD_HEAD)
    return Footer(summary_start=start, summary_offset_start=offsets_start, summary_crc=crc), raw


def read_summary_section(f: BinaryIO, file_size: int) -> SummarySection | None:
    """The footer and summary bytes of a file (one read); None without a footer.

    Raises:
        IndexFormatError: the footer's summary start lies outside the file.
    """
    got = read_footer(f, file_size)
    if got is None:
        return None
    footer, raw = got
    at = file_size - FOOTER_AT_END
    start = int(footer.summary_start)
    if start == 0:
        return SummarySection(footer, raw, 0, b"")
    if not len(MCAP_MAGIC) <= start <= at:
        raise IndexFormatError(f"the summary start {start} lies outside the file ({file_size} bytes)")
    f.seek(start)
    return SummarySection(footer, raw, start, f.read(at - start))


def read_record_at(f: BinaryIO, offset: int) -> Any:
    """The one record at byte ``offset`` (e.g. an Attachment or Metadata record its index
    points at), parsed by ``mcap``."""
    f.seek(offset)
    return next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))


def read_header(f: BinaryIO) -> Header:
    """The Header record after the opening magic.

    Raises:
        IndexFormatError: the first record is not a header."""
    f.seek(0)
    rec = next(iter(StreamReader(f, skip_magic=False, emit_chunks=True).records))
    if not isinstance(rec, Header):
        raise IndexFormatError(f"expected a header record after the magic, found {type(rec).__name__}")
    return rec


# -- writing -------------------------------------------------------------------------------------


class McapWriter:
    """Writes an MCAP file to a binary stream: the bytes of ``mcap.writer.Writer`` with its
    defaults (chunks of ~``chunk_size`` uncompressed bytes, message/chunk/attachment/metadata
    indexes, schemas and channels repeated in the summary, statistics, summary offsets and the
    summary CRC), plus :meth:`add_chunk` for chunks the caller builds.

    Per-message records (:meth:`add_message`, and the schemas and channels registered) gather in
    the open chunk, which is written once it exceeds ``chunk_size``, at :meth:`flush` and at
    :meth:`finish`. Attachments and metadata go to the stream at once, before the open chunk.
    """

    def __init__(self, stream: BinaryIO, *, chunk_size: int = 1 << 20, compression: str = "zstd") -> None:
        if compression not in COMPRESSIONS:
            raise UnsupportedCompressionError(f"unsupported compression {compression!r}")
        self.stream = stream
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.statistics = Statistics(attachment_count=0, channel_count=0, channel_message_counts={},
                                     chunk_count=0, message_count=0, message_end_time=0,
                                     message_start_time=0, metadata_count=0, schema_count=0)
        self._rb = RecordBuilder()  # records outside chunks, written at the next _write_records
        self._chunk = RecordBuilder()  # the open chunk's records
        self._chunk_messages = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}

    # -- records --------------------------------------------------------------------------------

    def start(self, profile: str = "", library: str = "") -> None:
        """The magic and the Header record."""
        self.stream.write(MCAP_MAGIC)
        Header(profile, library).write(self._rb)
        self._write_records()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A new schema (ids count from 1); its record goes into the open chunk."""
        sid = len(self.schemas) + 1
        schema = Schema(id=sid, data=data, encoding=encoding, name=name)
        self.schemas[sid] = schema
        self.statistics.schema_count += 1
        schema.write(self._chunk)
        self._maybe_finish_chunk()
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        """A new channel (ids count from 1; ``schema_id`` 0 = none); its record goes into the
        open chunk."""
        cid = len(self.channels) + 1
        channel = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata or {}))
        self.channels[cid] = channel
        self.statistics.channel_count += 1
        channel.write(self._chunk)
        self._maybe_finish_chunk()
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """One message (times in ns) into the open chunk."""
        st = self.statistics
        st.message_start_time = log_time if st.message_count == 0 else min(log_time, st.message_start_time)
        st.message_end_time = max(log_time, st.message_end_time)
        st.channel_message_counts[channel_id] = st.channel_message_counts.get(channel_id, 0) + 1
        st.message_count += 1
        if self._chunk_messages == 0:
            self._chunk_start = log_time
        else:
            self._chunk_start = min(self._chunk_start, log_time)
        self._chunk_end = max(self._chunk_end, log_time)
        self._chunk_index.setdefault(channel_id, []).append((log_time, self._chunk.count))
        self._chunk_messages += 1
        Message(channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time,
                sequence=sequence).write(self._chunk)
        self._maybe_finish_chunk()

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        """An Attachment record (with its CRC) and its index entry."""
        self._write_records()
        offset = self.stream.tell()
        self.statistics.attachment_count += 1
        att = Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)
        att.write(self._rb)
        self.attachment_indexes.append(AttachmentIndex(
            offset=offset, length=self._rb.count, create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._write_records()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A Metadata record (string keys and values) and its index entry."""
        self._write_records()
        offset = self.stream.tell()
        self.statistics.metadata_count += 1
        Metadata(name=name, metadata=dict(data)).write(self._rb)
        self.metadata_indexes.append(MetadataIndex(offset=offset, length=self._rb.count, name=name))
        self._write_records()

    def add_chunk(self, parts: tuple[bytes | memoryview, ...], index_records: bytes, *,
                  start_ns: int, end_ns: int, uncompressed_size: int, compression: str,
                  compressed_size: int, index_offsets: Mapping[int, int],
                  counts: Mapping[int, int]) -> ChunkIndex:
        """Append a whole Chunk record (``parts`` concatenated) and its MessageIndex records
        (``index_offsets``: channel id -> offset of its record within ``index_records``;
        ``counts``: messages per channel), after closing the open chunk. Returns its index."""
        self.flush_chunk()
        start = self.stream.tell()
        for p in parts:
            self.stream.write(p)
        chunk_len = self.stream.tell() - start
        mi = self.stream.tell()
        self.stream.write(index_records)
        ci = ChunkIndex(message_start_time=start_ns, message_end_time=end_ns, chunk_start_offset=start,
                        chunk_length=chunk_len,
                        message_index_offsets={c: mi + o for c, o in index_offsets.items()},
                        message_index_length=len(index_records), compression=compression,
                        compressed_size=compressed_size, uncompressed_size=uncompressed_size)
        self._account(ci, counts)
        return ci

    def _account(self, ci: ChunkIndex, counts: Mapping[int, int]) -> None:
        st = self.statistics
        st.message_start_time = (ci.message_start_time if st.message_count == 0
                                 else min(st.message_start_time, ci.message_start_time))
        st.message_end_time = max(st.message_end_time, ci.message_end_time)
        st.message_count += sum(counts.values())
        for c, k in counts.items():
            st.channel_message_counts[c] = st.channel_message_counts.get(c, 0) + k
        st.chunk_count += 1
        self.chunk_indexes.append(ci)

    # -- chunks and the end -------------------------------------------------------------------

    def _write_records(self) -> None:
        data = self._rb.end()
        if data:
            self.stream.write(data)

    def _maybe_finish_chunk(self) -> None:
        if self._chunk.count > self.chunk_size:
            self.flush_chunk()

    def flush_chunk(self) -> None:
        """Write the open chunk (if it holds a message) with its message indexes."""
        if self._chunk_messages == 0:
            return
        payload = self._chunk.end()
        data = compress(payload, self.compression)
        self._write_records()
        start = self.stream.tell()
        head = chunk_head(self._chunk_start, self._chunk_end, len(payload), zlib.crc32(payload),
                          self.compression, len(data))
        self.stream.write(head)
        self.stream.write(data)
        mi = self.stream.tell()
        rb = RecordBuilder()
        offsets = {}
        for cid, recs in self._chunk_index.items():
            offsets[cid] = mi + rb.count
            MessageIndex(channel_id=cid, records=recs).write(rb)
        index = rb.end()
        self.stream.write(index)
        ci = ChunkIndex(message_start_time=self._chunk_start, message_end_time=self._chunk_end,
                        chunk_start_offset=start, chunk_length=len(head) + len(data),
                        message_index_offsets=offsets, message_index_length=len(index),
                        compression=self.compression, compressed_size=len(data),
                        uncompressed_size=len(payload))
        self.chunk_indexes.append(ci)
        self.statistics.chunk_count += 1
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._chunk_index = {}

    def flush(self) -> None:
        """Close the open chunk and flush the stream (no fsync)."""
        self.flush_chunk()
        self._write_records()
        self.stream.flush()

    def finish(self) -> None:
        """The open chunk, DataEnd, the summary section, the footer and the closing magic
        (the stream stays open)."""
        self.flush_chunk()
        DataEnd(0).write(self._rb)
        self._write_records()
        summary_start = self.stream.tell()
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(op: int, records: Any) -> None:
            at = sb.count
            for rec in records:
                rec.write(sb)
            offsets.append(SummaryOffset(group_opcode=op, group_start=summary_start + at,
                                         group_length=sb.count - at))

        group(Opcode.SCHEMA, self.schemas.values())
        group(Opcode.CHANNEL, self.channels.values())
        group(Opcode.STATISTICS, [self.statistics])
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        offset_start = summary_start + sb.count
        for so in offsets:
            so.write(sb)
        summary = sb.end()
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, FOOTER_RECORD - RECORD_HEAD, summary_start,
                                  offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self.stream.write(summary)
        Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc).write(self._rb)
        self._write_records()
        self.stream.write(MCAP_MAGIC)
