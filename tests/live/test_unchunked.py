"""A recorder that writes its messages outside chunks (mcap ``use_chunking=False``) is followed too."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer

from ctxlog.live.follow import McapTail


def _unchunked_copy(src: Path, dst: Path) -> list[tuple[str, int, bytes]]:
    """``src``'s schemas, channels and messages rewritten with mcap's Writer, no chunks."""
    written = []
    with open(src, "rb") as f, open(dst, "wb") as out:
        w = Writer(out, use_chunking=False)
        w.start()
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, msg in make_reader(f).iter_messages():
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding,
                    schema_ids[schema.id] if schema is not None else 0, channel.metadata)
            w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time)
            written.append((channel.topic, msg.log_time, msg.data))
        w.finish()
    return written


def test_poll_reads_unchunked_messages(sample_logs: Path, tmp_path: Path) -> None:
    dst = tmp_path / "unchunked.mcap"
    written = _unchunked_copy(sample_logs / "S1_T1.mcap", dst)
    tail = McapTail(dst)
    try:
        got = tail.poll()
    finally:
        tail.close()
    assert tail.ended and tail.chunks == 0
    assert [(c.topic, m.log_time, m.data) for c, m in got] == written
