"""The MCAP byte layer (ctxlog/log/mcapio.py) against the mcap package's own writer and readers.

Checked with mcap's public API only: the bytes McapWriter writes equal mcap.writer.Writer's for
the same calls; every file LogWriter writes (bulk chunks, frame chunks, per-message chunks, copied
chunks) reads back in mcap's reader exactly as in LogReader; and the summary (statistics, chunk
indexes, message indexes, summary offsets) agrees with a record-by-record scan of the file.
"""

from __future__ import annotations

import collections
import io
import re
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from ctxlog.log import LogReader, LogWriter, McapWriter, Topic, rewrite
from ctxlog.log.mcapio import (
    ChunkFormatError,
    chunk_payload,
    read_summary_section,
)

from .conftest import T0

REPO = Path(__file__).resolve().parents[2]


def _script(w: object) -> None:
    """The same calls for either writer: schemas and channels between messages, more than
    one chunk, attachments and metadata while a chunk is open, a schemaless channel."""
    s1 = w.register_schema("a.Schema", "jsonschema", b'{"type": "object"}')  # type: ignore[attr-defined]
    c1 = w.register_channel("/a", "json", s1, {"k": "v"})  # type: ignore[attr-defined]
    c0 = w.register_channel("/schemaless", "json", 0, {})  # type: ignore[attr-defined]
    rng = np.random.default_rng(3)
    for i in range(400):
        t = T0 + int(rng.integers(0, 10**9))  # out of time order within and across chunks
        w.add_message(c1 if i % 3 else c0, t, bytes(rng.integers(0, 255, 50 + i % 7, dtype=np.uint8)),  # type: ignore[attr-defined]
                      t + 5, i)
        if i == 150:
            s2 = w.register_schema("b.Schema", "protobuf", b"\x01\x02")  # type: ignore[attr-defined]
            w.register_channel("/b", "protobuf", s2, {})  # type: ignore[attr-defined]
            w.add_attachment(T0, T0 + 1, "x.bin", "application/octet-stream", b"\0" * 100)  # type: ignore[attr-defined]
        if i == 151:
            w.add_message(3, T0 + 7, b"b", T0 + 7, 0)  # type: ignore[attr-defined]
        if i == 300:
            w.add_metadata("m", {"a": "1", "b": "2"})  # type: ignore[attr-defined]


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_mcap_writer_writes_the_bytes_of_mcaps_writer(compression: str) -> None:
    theirs, ours = io.BytesIO(), io.BytesIO()
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}[compression]
    mw = Writer(theirs, chunk_size=4096, compression=comp)
    mw.start(profile="p", library="lib")
    _script(mw)
    mw.finish()
    cw = McapWriter(ours, chunk_size=4096, compression=compression)
    cw.start(profile="p", library="lib")
    _script(cw)
    cw.finish()
    assert len(cw.chunk_indexes) > 3  # the script spans several chunks
    assert ours.getvalue() == theirs.getvalue()


@pytest.fixture
def every_kind(tmp_path: Path, log_file: Path) -> list[Path]:
    """The conftest log (bulk kinematics, frame chunks, labels, events, metadata, attachment),
    one with frames through the shared chunks and lz4, and a rewrite of the first that copies
    chunks raw and re-packs the ones holding a dropped channel."""
    shared = tmp_path / "shared.mcap"
    with LogWriter(shared, compression="lz4", frame_chunks=False, chunk_size=1 << 14) as w:
        t = T0 + np.arange(3000, dtype=np.int64) * 10**6
        w.write_scalars("/s", t, np.cos(t / 1e9), {"unit": "m"})
        for k in range(0, 3000, 33):
            w.add_frame("/camera/x", int(t[k]), bytes([k % 251]) * 700)
        w.write_logs("/log", [(int(t[9]), "INFO", "hello", "test")])
        w.write_scalars("/s", t + 3 * 10**9, np.sin(t / 1e9))  # a second block on the same channel
    out = tmp_path / "rewritten.mcap"
    stats = rewrite(log_file, out, drop=lambda topic: topic == Topic.LABEL_SUBTASK,
                    add=lambda w: w.write_scalars("/added", np.array([T0]), np.array([1.0])))
    assert stats["chunks_copied"] > 0 and stats["chunks_repacked"] > 0
    return [log_file, shared, out]


def _scan(path: Path) -> dict[str, object]:
    """Everything a record-by-record read of the whole file (chunk CRCs and the data CRC
    checked by mcap) counts, independently of any index."""
    counts: collections.Counter[int] = collections.Counter()
    times: list[int] = []
    kinds: collections.Counter[type] = collections.Counter()
    schemas, channels = set(), set()
    with open(path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
            kinds[type(rec)] += 1
            inner = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else [rec]
            for r in inner:
                if isinstance(r, Message):
                    counts[r.channel_id] += 1
                    times.append(r.log_time)
                elif type(r).__name__ == "Schema":
                    schemas.add(r.id)
                elif type(r).__name__ == "Channel":
                    channels.add(r.id)
    return {"counts": counts, "start": min(times), "end": max(times), "chunks": kinds[Chunk],
            "schemas": schemas, "channels": channels, "kinds": kinds}


def test_written_files_agree_with_mcaps_reader_and_a_full_scan(every_kind: list[Path]) -> None:
    for path in every_kind:
        scan = _scan(path)
        with open(path, "rb") as f, LogReader(path) as r:
            mr = make_reader(f, validate_crcs=True)
            summary = mr.get_summary()
            assert summary is not None
            st = summary.statistics
            # statistics = what the scan counts
            assert dict(st.channel_message_counts) == dict(scan["counts"]), path.name
            assert (st.message_start_time, st.message_end_time) == (scan["start"], scan["end"])
            assert st.chunk_count == scan["chunks"] == len(summary.chunk_indexes)
            assert st.message_count == sum(scan["counts"].values())  # type: ignore[attr-defined]
            assert st.schema_count == len(summary.schemas) and st.channel_count == len(summary.channels)
            assert set(summary.channels) >= scan["channels"]  # type: ignore[operator]
            kinds = {k.__name__: n for k, n in scan["kinds"].items()}  # type: ignore[attr-defined]
            assert st.attachment_count == kinds.get("Attachment", 0) == len(summary.attachment_indexes)
            assert st.metadata_count == kinds.get("Metadata", 0) == len(summary.metadata_indexes)
            # ours and mcap's summaries are the same records
            assert r.summary.chunk_indexes == summary.chunk_indexes
            assert r.summary.channels == summary.channels and r.summary.schemas == summary.schemas
            assert r.summary.statistics == st
            assert [m.name for m in r.metadata_records()] == [m.name for m in mr.iter_metadata()]
            assert [(a.name, a.data) for a in r.attachment_records()] == [(a.name, a.data)
                                                                        for a in mr.iter_attachments()]
            assert r.header() == (mr.get_header().profile, mr.get_header().library)
            # every chunk index points at its chunk, and its message indexes at its messages
            for ci in summary.chunk_indexes:
                f.seek(ci.chunk_start_offset)
                op = f.read(1)[0]
                f.read(8)
                chunk = Chunk.read(ReadDataStream(f))
                assert op == Opcode.CHUNK and chunk.compression == ci.compression
                assert len(chunk.data) == ci.compressed_size and chunk.uncompressed_size == ci.uncompressed_size
                records = breakup_chunk(chunk, validate_crc=True)
                msgs = [m for m in records if isinstance(m, Message)]
                assert (min(m.log_time for m in msgs), max(m.log_time for m in msgs)) == \
                    (ci.message_start_time, ci.message_end_time)
                recs = _message_records(_decompressed(chunk))
                assert len(recs) == len(msgs)
                for cid, at in ci.message_index_offsets.items():
                    f.seek(at)
                    mi = next(iter(StreamReader(f, skip_magic=True).records))
                    assert isinstance(mi, MessageIndex) and mi.channel_id == cid
                    assert sorted(o for _, o in mi.records) == sorted(o for o, m in recs.items() if m.channel_id == cid)
                    assert all(recs[o].log_time == t for t, o in mi.records)
            # summary offsets: each group holds records of its opcode only
            f.seek(summary_offsets_start(path))
            groups = [rec for rec in StreamReader(f, skip_magic=True).records if type(rec).__name__ == "SummaryOffset"]
            assert {g.group_opcode for g in groups} >= {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS,
                                                        Opcode.CHUNK_INDEX}
            for g in groups:
                f.seek(g.group_start)
                data = f.read(g.group_length)
                pos = 0
                while pos < len(data):
                    assert data[pos] == g.group_opcode
                    pos += 9 + int.from_bytes(data[pos + 1:pos + 9], "little")
                assert pos == len(data)
            # every message, in log-time order, as mcap reads it and as LogReader reads it
            for topic in r.topics:
                theirs = [(m.log_time, m.data) for _, _, m in mr.iter_messages(topics=[topic])]
                index = r.message_index(topic)
                assert index is not None, topic
                ours = list(zip(index[0].tolist(), r.payloads(topic, np.arange(len(index[0]))), strict=True))
                assert ours == theirs, (path.name, topic)


def _decompressed(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)  # type: ignore[no-any-return]
    return chunk.data


def _message_records(payload: bytes) -> dict[int, Message]:
    """Message records of a decompressed chunk by their offset, walking record by record."""
    out, pos = {}, 0
    while pos < len(payload):
        op, n = payload[pos], int.from_bytes(payload[pos + 1:pos + 9], "little")
        if op == Opcode.MESSAGE:
            out[pos] = Message.read(ReadDataStream(io.BytesIO(payload[pos + 9:pos + 9 + n])), n)
        pos += 9 + n
    assert pos == len(payload)
    return out


def _chunk_bytes(path: Path, ci: object) -> bytes:
    with open(path, "rb") as f:
        f.seek(ci.chunk_start_offset)  # type: ignore[attr-defined]
        return f.read(ci.chunk_length)  # type: ignore[attr-defined]


def summary_offsets_start(path: Path) -> int:
    with open(path, "rb") as f:
        sec = read_summary_section(f, path.stat().st_size)
    assert sec is not None
    return int(sec.footer.summary_offset_start)


def test_chunk_payload_names_what_is_wrong(log_file: Path) -> None:
    with LogReader(log_file) as r:
        ci = r.summary.chunk_indexes[0]
    raw = bytearray(_chunk_bytes(log_file, ci))
    assert chunk_payload(bytes(raw), ci)[1]  # intact: CRC checked
    raw[-1] ^= 0xFF  # the last compressed byte
    with pytest.raises(ChunkFormatError, match=r"CRC mismatch|does not decompress"):
        chunk_payload(bytes(raw), ci)
    with pytest.raises(ChunkFormatError, match="no chunk record here"):
        chunk_payload(b"\x05" + bytes(raw[1:]), ci)
    with pytest.raises(ChunkFormatError, match=r"says .* bytes, its index"):
        chunk_payload(bytes(raw[:-1]), ci)


def test_no_private_name_of_mcap_is_touched() -> None:
    """Name-mangled attributes, mcap's private modules and underscored mcap names appear nowhere
    in the shipped packages; opcodes come from mcap.opcode and the magic from mcapio."""
    bad = re.compile(r"_Writer__|_Reader__|\._summary\b|\._read_index|\._chunk_data|from mcap\._|"
                     r"from mcap[\w.]* import[^\n]*\b_[a-z]|mcap\.\w+\._\w")
    magic = re.compile(r"MCAP_MAGIC\s*=|\\x89MCAP0|_OP_[A-Z_]+\s*=")
    hits = []
    for pkg in ("ctxlog", "converters", "viewers"):
        for p in sorted((REPO / pkg).rglob("*.py")):
            text = p.read_text()
            rel = p.relative_to(REPO).as_posix()
            hits += [f"{rel}: {m.group(0)}" for m in bad.finditer(text)]
            if rel != "ctxlog/log/mcapio.py":
                hits += [f"{rel}: {m.group(0)}" for m in magic.finditer(text)]
    assert hits == []
