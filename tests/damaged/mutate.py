"""Damage MCAP files the way disks, copies and hostile hands do: byte flips, stale CRCs,
indexes pointing past the data. Locations come from the file's own summary (read with mcap)."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader

from ctxlog.log import KinLayout, LogReader, LogWriter


@dataclass(frozen=True)
class ChunkAt:
    """Where one chunk's fields sit in its file (absolute byte offsets)."""

    offset: int
    length: int
    topics: tuple[str, ...]
    crc_at: int
    data_at: int
    data_len: int
    compression: str
    messages: int


def chunks(path: Path) -> list[ChunkAt]:
    """Every chunk of ``path`` in file order, with its topics and message count."""
    buf = path.read_bytes()
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    out = []
    for ci in s.chunk_indexes:
        o = ci.chunk_start_offset
        crc_at = o + 9 + 24
        (clen,) = struct.unpack_from("<I", buf, crc_at + 4)
        comp = buf[crc_at + 8:crc_at + 8 + clen].decode()
        (dlen,) = struct.unpack_from("<Q", buf, crc_at + 8 + clen)
        n = sum(s.statistics.channel_message_counts[c] for c in ci.message_index_offsets) \
            if len(s.chunk_indexes) == 1 else None
        topics = tuple(sorted(s.channels[c].topic for c in ci.message_index_offsets))
        out.append(ChunkAt(o, ci.chunk_length, topics, crc_at, crc_at + 8 + clen + 8, dlen, comp,
                           n if n is not None else _count(path, ci)))
    return out


def _count(path: Path, ci: object) -> int:
    with LogReader(path) as r:
        return sum(len(r.read_index(ci, c)[0]) for c in ci.message_index_offsets)


def first_chunk(path: Path, topic: str) -> ChunkAt:
    return next(c for c in chunks(path) if topic in c.topics)


def patched(src: Path, dst: Path, edits: dict[int, bytes]) -> Path:
    """``dst`` = ``src`` with the bytes at each offset replaced (same length)."""
    buf = bytearray(src.read_bytes())
    for at, b in edits.items():
        buf[at:at + len(b)] = b
    dst.write_bytes(bytes(buf))
    return dst


def flip(src: Path, dst: Path, at: int, mask: int = 0x01) -> Path:
    buf = bytearray(src.read_bytes())
    buf[at] ^= mask
    dst.write_bytes(bytes(buf))
    return dst


def rechunked(src: Path, dst: Path, *, chunk_size: int = 1 << 16, compression: str = "zstd") -> Path:
    """A copy of ``src`` written by LogWriter with smaller chunks (kinematics re-encoded, the
    other channels copied message by message)."""
    with LogReader(src) as r, LogWriter(dst, chunk_size=chunk_size, compression=compression) as w:
        kin = set(r.kinematics_topics())
        s = r.summary
        for topic in sorted(kin):
            w.write_kinematics(topic, r.kinematics(topic), metadata=dict(r._channel(topic).metadata))
        sid = {k: w.register_schema(v.name, v.encoding, v.data) for k, v in s.schemas.items()}
        cid = {k: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata)
               for k, c in s.channels.items() if c.topic not in kin}
        for _, ch, m in r.raw_messages([t for t in r.topics if t not in kin]):
            w.writer.add_message(cid[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        for name, md in r.metadata().items():
            w.writer.add_metadata(name, md)
    return dst


def stale_crc_edit(src: Path, dst: Path, topic: str, n_messages: int = 500) -> tuple[Path, ChunkAt]:
    """Zero the x/y/z position of ``n_messages`` messages of the first ``topic`` chunk of an
    uncompressed log, keeping the chunk's old CRC: the messages still decode, to other values
    (what an edited, recompressed chunk with a stale CRC looks like)."""
    c = first_chunk(src, topic)
    if c.compression != "":
        raise ValueError(f"{src}: chunk at {c.offset} is {c.compression}-compressed; rechunk with compression='none'")
    buf = bytearray(src.read_bytes())
    with LogReader(src) as r:
        ci = next(ci for ci in r.summary.chunk_indexes if ci.chunk_start_offset == c.offset)
        ch = r._channel(topic)
        _, offs = r.read_index(ci, ch.id)
        slots = KinLayout.from_channel_metadata(ch.metadata).slots["position"]
    for o in offs[:n_messages].tolist():
        for s in slots:
            a = c.data_at + o + 31 + s
            buf[a:a + 8] = bytes(8)
    dst.write_bytes(bytes(buf))
    return dst, c
