"""Salvage a truncated or damaged MCAP file: keep every complete, intact chunk.

A crashed recorder leaves no footer; a damaged disk or copy leaves chunks whose CRC, compression
or records are broken. ``recover`` reads the file record by record, skips every chunk that fails
(counting the messages its message indexes list, when they survive) and writes what is intact
into a new, indexed log. When chunks were skipped, the output carries the metadata record
``ctxlog.damage`` (see docs/damaged-input.md) so that later analyses can name the gap.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from .errors import LogReadError, NotMcapError
from .mcapio import MCAP_MAGIC
from .names import Meta
from .writer import LogWriter

# What a damaged record makes the mcap stream reader, the decompressors or the record parsers raise
_RECORD_ERRORS: tuple[type[BaseException], ...] = (McapError, ValueError, zlib.error, zstandard.ZstdError,
                                                   RuntimeError, struct.error, EOFError, KeyError,
                                                   IndexError, OverflowError, MemoryError)
_SUMMARY_ERRORS: tuple[type[BaseException], ...] = (*_RECORD_ERRORS, OSError)  # a summary read


@dataclass
class LostChunk:
    """A chunk left out: byte offset in the source, what failed, its log-time span (ns, from the
    chunk record's header) and the messages its message indexes list per topic."""

    offset: int
    reason: str
    start_ns: int
    end_ns: int
    messages: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"offset": self.offset, "reason": self.reason, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "messages": dict(self.messages)}


@dataclass
class RecoveryReport:
    """What `recover` saved, and what it could not. Times in ns."""

    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    last_good_ns: int | None = None
    per_topic: dict[str, int] = field(default_factory=dict)
    stopped_at_byte: int = 0
    reason: str = ""
    lost: list[LostChunk] = field(default_factory=list)
    truncated: bool = False  # reading stopped at an incomplete record: the rest of the file is lost

    @property
    def lost_messages(self) -> int:
        """Messages of skipped chunks, as their message indexes list them (0 when those are gone too)."""
        return sum(sum(c.messages.values()) for c in self.lost)

    def lost_per_topic(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self.lost:
            for t, n in c.messages.items():
                out[t] = out.get(t, 0) + n
        return out


def damage_metadata(src: Path, rep: RecoveryReport) -> dict[str, str]:
    """The ``ctxlog.damage`` metadata record of a recovered log (string values, as MCAP wants)."""
    return {"source": str(src), "chunks_lost": str(rep.bad_chunks), "messages_lost": str(rep.lost_messages),
            "messages_lost_per_topic": json.dumps(rep.lost_per_topic(), sort_keys=True),
            "gaps": json.dumps([c.to_dict() for c in rep.lost])}


def _summary_records(src: Path, kind: type[Schema] | type[Channel]) -> dict[int, Any]:
    """Schemas or channels of ``src``'s summary section, when it is present and readable ({} otherwise)."""
    from mcap.reader import SeekingReader

    try:
        with open(src, "rb") as f:
            summary = SeekingReader(f, record_size_limit=1 << 28).get_summary()
    except _SUMMARY_ERRORS:  # too short to seek to a footer, ...
        return {}
    if summary is None:
        return {}
    return dict(summary.schemas if kind is Schema else summary.channels)


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
            overwrite: bool = False) -> RecoveryReport:
    """Copy every readable record of ``src`` into a complete, indexed ``dst``.

    Chunks that fail their CRC, decompression or record parsing are skipped and listed in
    ``RecoveryReport.lost``; reading stops at the first incomplete record (a truncated file).

    Raises:
        LogReadError: ``src`` is missing, a directory, not MCAP, or holds no intact message.
    """
    src, dst = Path(src), Path(dst)
    if src.is_dir():
        raise LogReadError(f"{src}: is a directory, expected an .mcap file")
    try:
        with open(src, "rb") as f:
            head = f.read(8)
    except FileNotFoundError:
        raise LogReadError(f"{src}: no such file") from None
    except OSError as err:
        raise LogReadError(f"{src}: cannot be read ({err.strerror or err})") from None
    if head != MCAP_MAGIC:
        raise NotMcapError(src, head)
    rep = RecoveryReport()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    sid_map: dict[int, int] = {}
    cid_map: dict[int, int] = {}
    schemas.update(_summary_records(src, Schema))  # channels defined in a lost chunk stay known
    channels.update(_summary_records(src, Channel))
    with open(src, "rb") as f, LogWriter(dst, overwrite=overwrite) as w:
        mw = w.writer

        def on_message(m: Message) -> None:
            ch = channels.get(m.channel_id)
            if ch is None:
                return
            if ch.id not in cid_map:
                sid = 0
                if ch.schema_id in schemas:
                    if ch.schema_id not in sid_map:
                        s = schemas[ch.schema_id]
                        sid_map[ch.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                    sid = sid_map[ch.schema_id]
                cid_map[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
            mw.add_message(cid_map[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
            rep.messages += 1
            rep.per_topic[ch.topic] = rep.per_topic.get(ch.topic, 0) + 1
            rep.last_good_ns = m.log_time if rep.last_good_ns is None else max(rep.last_good_ns, m.log_time)

        def on_record(rec: object) -> None:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                on_message(rec)
            elif isinstance(rec, Metadata):
                mw.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                mw.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)

        reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 32)
        lost: LostChunk | None = None  # the skipped chunk whose message indexes may follow
        at = len(MCAP_MAGIC)
        try:
            for rec in reader.records:
                if isinstance(rec, MessageIndex):
                    if lost is not None:
                        ch = channels.get(rec.channel_id)
                        topic = ch.topic if ch is not None else f"channel {rec.channel_id}"
                        lost.messages[topic] = lost.messages.get(topic, 0) + len(rec.records)
                elif isinstance(rec, Chunk):
                    lost = None
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except _RECORD_ERRORS as err:
                        rep.bad_chunks += 1
                        lost = LostChunk(at, f"{type(err).__name__}: {err}", int(rec.message_start_time),
                                         int(rec.message_end_time))
                        rep.lost.append(lost)
                        rep.reason = f"{rep.bad_chunks} corrupt chunk(s) skipped"
                        at = f.tell()
                        continue
                    rep.chunks += 1
                    for r in inner:
                        on_record(r)
                else:
                    lost = None
                    on_record(rec)
                at = rep.stopped_at_byte = f.tell()
            rep.reason = rep.reason or "file complete"
        except _RECORD_ERRORS as err:
            rep.truncated = True
            why = "stopped at the first incomplete record"
            rep.reason = (f"{rep.reason}; {why}" if rep.reason else why) + f" ({type(err).__name__})"
        if rep.messages == 0:
            w.abort()
            raise LogReadError(f"{src}: nothing recoverable (no intact chunk); {rep.reason}")
        if rep.lost:
            mw.add_metadata(Meta.DAMAGE, damage_metadata(src, rep))
    return rep


def damage_found(src: str | os.PathLike[str]) -> str | None:
    """Why ``src`` cannot be read whole (a damaged or missing summary, a damaged chunk), or None.

    Every chunk is decompressed and CRC-checked (see :meth:`LogReader.verify_chunks`).
    """
    from .errors import DamagedLogError, TruncatedLogError
    from .reader import LogReader

    try:
        with LogReader(src) as r:
            check = r.verify_chunks()
    except (TruncatedLogError, DamagedLogError) as err:
        return str(err)
    if check.damaged:
        d = check.damaged[0]
        return f"{len(check.damaged)} damaged chunk(s), the first at byte offset {d.offset}: {d.reason}"
    return None


def salvage(src: str | os.PathLike[str], workdir: str | os.PathLike[str]) -> tuple[Path, RecoveryReport | None]:
    """The intact part of ``src`` to analyse with ``--salvage``: ``src`` itself when nothing is
    damaged (report None), else a log recovered into ``workdir`` (``ctxlog.damage`` metadata
    names the gaps; the report says what was lost)."""
    src = Path(src)
    if damage_found(src) is None:
        return src, None
    dst = Path(workdir) / f"{src.stem}.salvaged.mcap"
    return dst, recover(src, dst, overwrite=True)


def data_quality(src: str | os.PathLike[str], rep: RecoveryReport) -> dict[str, Any]:
    """The data-quality finding of a salvaged analysis: what was left out, where and when (ns)."""
    return {"code": "damaged-chunks-skipped" if rep.lost else "truncated-log-salvaged", "source": str(src),
            "chunks_lost": rep.bad_chunks, "messages_lost": rep.lost_messages,
            "messages_lost_per_topic": rep.lost_per_topic(), "gaps": [c.to_dict() for c in rep.lost],
            "truncated": rep.truncated, "stopped_at_byte": rep.stopped_at_byte, "last_good_ns": rep.last_good_ns,
            "note": rep.reason}
