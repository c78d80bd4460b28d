"""Salvage a truncated MCAP file (a crashed recorder leaves no footer): keep every complete chunk."""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from .errors import LogReadError, NotMcapError
from .reader import MCAP_MAGIC
from .writer import LogWriter


@dataclass
class RecoveryReport:
    """What `recover` saved. Times in ns."""

    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    last_good_ns: int | None = None
    per_topic: dict[str, int] = field(default_factory=dict)
    stopped_at_byte: int = 0
    reason: str = ""


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
            overwrite: bool = False) -> RecoveryReport:
    """Copy every readable record of ``src`` into a complete, indexed ``dst``."""
    src, dst = Path(src), Path(dst)
    with open(src, "rb") as f:
        head = f.read(8)
    if head != MCAP_MAGIC:
        raise NotMcapError(src, head)
    rep = RecoveryReport()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    sid_map: dict[int, int] = {}
    cid_map: dict[int, int] = {}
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
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except (McapError, ValueError, zlib.error) as err:
                        rep.bad_chunks += 1
                        rep.reason = f"corrupt chunk skipped: {err}"
                        continue
                    rep.chunks += 1
                    for r in inner:
                        on_record(r)
                else:
                    on_record(rec)
                rep.stopped_at_byte = f.tell()
            rep.reason = rep.reason or "file complete"
        except (McapError, struct.error, EOFError, ValueError) as err:
            rep.reason = f"stopped at the first incomplete record ({type(err).__name__})"
        if rep.messages == 0:
            w.abort()
            raise LogReadError(f"{src}: nothing recoverable (no complete chunk); {rep.reason}")
    return rep
