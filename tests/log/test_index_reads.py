"""Messages cut out of their chunks by the message index equal what the mcap reader parses.

``LogReader`` reads frames, labels, events and logs through the chunk message indexes (no
record parsing, random access by position); these tests hold that path to the ``mcap``
package's own ``iter_messages`` on files written by ctxlog and by plain ``mcap`` writers
(several channels interleaved in one chunk, chunks overlapping in time, no message index).
"""

from __future__ import annotations

import itertools
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from ctxlog.log import LogReader, LogWriter
from ctxlog.log.errors import LogReadError
from ctxlog.log.schemas import EVENT_SCHEMA, IMAGE_SCHEMA

from .conftest import T0

CAM = "/camera/endoscope"


def _mcap_payloads(path: Path, topic: str, start: int | None = None, stop: int | None = None
                   ) -> list[tuple[int, bytes]]:
    """The mcap reader's messages of ``topic`` in log-time order within [start, stop) (the
    window applied here: mcap's window arguments changed names in 1.6)."""
    with open(path, "rb") as f:
        return [(m.log_time, bytes(m.data)) for _, _, m in
                make_reader(f).iter_messages(topics=[topic], log_time_order=True)
                if (start is None or m.log_time >= start) and (stop is None or m.log_time < stop)]


def _foreign(path: Path, *, index: bool = True, chunk_size: int = 4096) -> None:
    """Frames and events interleaved in small zstd chunks by mcap's own Writer, written out of
    time order so that chunks overlap in time (equal stamps included)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.Event_pb2 import Event
    from mcap_protobuf.schema import build_file_descriptor_set

    rng = np.random.default_rng(3)
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD, use_chunking=True,
                   index_types=IndexType.ALL if index else IndexType.CHUNK | IndexType.METADATA)
        w.start(profile="", library="test")
        s_img = w.register_schema(IMAGE_SCHEMA, "protobuf",
                                  build_file_descriptor_set(CompressedImage).SerializeToString())
        s_ev = w.register_schema(EVENT_SCHEMA, "protobuf", build_file_descriptor_set(Event).SerializeToString())
        c_img = w.register_channel(CAM, "protobuf", s_img)
        c_ev = w.register_channel("/events/x", "protobuf", s_ev)
        times = T0 + np.arange(300) * 33_333_333
        order = rng.permutation(300)
        times[17] = times[16]  # an equal stamp
        for k, i in enumerate(order.tolist()):
            img = CompressedImage(format="jpeg", data=rng.bytes(int(rng.integers(50, 900))))
            w.add_message(c_img, int(times[i]), img.SerializeToString(), int(times[i]), k)
            if i % 7 == 0:
                ev = Event()
                ev.start_time.FromNanoseconds(int(times[i]))
                w.add_message(c_ev, int(times[i]), ev.SerializeToString(), int(times[i]), k)
        w.finish()


@pytest.mark.parametrize("kind", ["ctxlog", "foreign"])
def test_indexed_reads_equal_the_mcap_reader(tmp_path: Path, log_file: Path, kind: str) -> None:
    if kind == "ctxlog":
        path = log_file
    else:
        path = tmp_path / "foreign.mcap"
        _foreign(path)
    with LogReader(path) as r:
        if kind == "foreign":  # what the fixture is for: shared and time-overlapping chunks
            cis = r.summary.chunk_indexes
            assert any(len(ci.message_index_offsets) > 1 for ci in cis)
            assert any(a.message_end_time > b.message_start_time for a, b in itertools.pairwise(cis))
        topics = [t for t in r.topics if t == CAM or t.startswith(("/events", "/labels"))]
        assert CAM in topics
        for topic in topics:
            want = _mcap_payloads(path, topic)
            index = r.message_index(topic)
            assert index is not None
            assert index[0].tolist() == [t for t, _ in want]  # log-time order, ties as mcap orders them
            assert r.payloads(topic, np.arange(len(want))) == [d for _, d in want]
        want = _mcap_payloads(path, CAM)
        frames = list(r.frames(CAM))
        assert [(f.t_ns, f.data) for f in frames] == [(t, _image_data(d)) for t, d in want]
        # random access, out of order and repeated
        pos = [len(want) - 1, 0, 17, 16, 17, 5]
        assert [(f.t_ns, f.data) for f in r.frames_at(CAM, pos)] == [(want[i][0], _image_data(want[i][1])) for i in pos]
        # time windows are half open, as the mcap reader's
        a, b = want[10][0], want[40][0]
        assert [f.t_ns for f in r.frames(CAM, a, b)] == [t for t, _ in _mcap_payloads(path, CAM, a, b)]


def _image_data(payload: bytes) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage.FromString(payload).data


def test_without_message_indexes_the_mcap_reader_is_used(tmp_path: Path) -> None:
    path = tmp_path / "noindex.mcap"
    _foreign(path, index=False)
    with LogReader(path) as r:
        assert r.message_index(CAM) is None
        with pytest.raises(LogReadError, match="does not cover"):
            r.payloads(CAM, [0])
        frames = list(r.frames(CAM))
    assert [f.t_ns for f in frames] == [t for t, _ in _mcap_payloads(path, CAM)]


def test_an_index_pointing_nowhere_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "v.mcap"
    with LogWriter(path, compression="none") as w:
        for i in range(5):
            w.add_frame(CAM, T0 + i * 10**7, bytes([i]) * 100)
    raw = bytearray(path.read_bytes())
    with LogReader(path) as r:
        ci = r.summary.chunk_indexes[0]
        cid = r._channel(CAM).id
        mi = ci.message_index_offsets[cid]
    # the first (time, offset) pair of the message index: point its offset into the middle of a record
    (off,) = struct.unpack_from("<Q", raw, mi + 9 + 6 + 8)
    struct.pack_into("<Q", raw, mi + 9 + 6 + 8, off + 3)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    with LogReader(bad) as r, pytest.raises(LogReadError, match=r"bad\.mcap: /camera/endoscope: the message index points"):
        r.frames_at(CAM, [0])


def test_a_rewritten_file_is_read_afresh(tmp_path: Path) -> None:
    """Summaries are kept per file identity: a file replaced at the same path (new inode) or
    rewritten in place (new size / mtime) is parsed again."""
    path = tmp_path / "v.mcap"
    with LogWriter(path) as w:
        w.add_frame(CAM, T0, b"a" * 10)
    with LogReader(path) as r:
        assert r.topics == [CAM]
    with LogWriter(path, overwrite=True) as w:
        w.add_frame("/camera/other", T0, b"b" * 10)
    with LogReader(path) as r:
        assert r.topics == ["/camera/other"]
    data = path.read_bytes()
    with LogWriter(tmp_path / "w.mcap") as w:
        w.add_frame("/camera/third", T0, b"c" * 10)
        w.add_frame("/camera/third", T0 + 1, b"c" * 10)
    with open(path, "r+b") as f:  # the same inode, other bytes
        f.write((tmp_path / "w.mcap").read_bytes())
        f.truncate()
    assert path.read_bytes() != data
    with LogReader(path) as r:
        assert r.topics == ["/camera/third"] and len(list(r.frames("/camera/third"))) == 2


def test_summaries_are_kept_by_footer_not_by_mtime(tmp_path: Path) -> None:
    """The summary cache key holds the footer (summary offset and CRC): two files that differ
    only in content get different keys; a file without a summary CRC is parsed every time."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for p, n in ((a, 3), (b, 4)):
        with LogWriter(p) as w:
            for i in range(n):
                w.add_frame(CAM, T0 + i, b"x" * 10)
    with LogReader(a) as ra, LogReader(b) as rb:
        ka, kb = ra.summary_key, rb.summary_key
        assert ka is not None and kb is not None and ka[3] != kb[3]
    plain = tmp_path / "nocrc.mcap"
    with open(plain, "wb") as f:
        w = Writer(f, enable_crcs=False)
        w.start()
        w.finish()
    with LogReader(plain) as r:
        assert r.summary_key is None


def _corrupt_first_index_entry(tmp_path: Path, name: str, patch) -> Path:  # type: ignore[no-untyped-def]
    """A copy of a two-camera log with the first camera's message index patched by ``patch``."""
    path = tmp_path / "two.mcap"
    if not path.exists():
        with LogWriter(path, compression="none") as w:
            for i in range(5):
                w.add_frame(CAM, T0 + i * 10**7, bytes([i]) * 100)
                w.add_frame("/camera/other", T0 + i * 10**7, bytes([i + 9]) * 100)
    raw = bytearray(path.read_bytes())
    with LogReader(path) as r:
        ci = next(c for c in r.summary.chunk_indexes if r._channel(CAM).id in c.message_index_offsets)
        other = next(c for c in r.summary.chunk_indexes if r._channel("/camera/other").id in c.message_index_offsets)
        mi = ci.message_index_offsets[r._channel(CAM).id]
    patch(raw, mi, ci, other)
    bad = tmp_path / name
    bad.write_bytes(bytes(raw))
    return bad


def test_corrupt_message_indexes_are_reported_with_the_file(tmp_path: Path) -> None:
    def huge(raw, mi, ci, other):  # type: ignore[no-untyped-def]  # an offset past the chunk (>= 2**63 as int64)
        struct.pack_into("<Q", raw, mi + 9 + 6 + 8, 2**63 + 5)

    def short(raw, mi, ci, other):  # type: ignore[no-untyped-def]  # records longer than the index record
        struct.pack_into("<I", raw, mi + 9 + 2, 10_000)

    for name, patch, msg in (("huge.mcap", huge, "points beyond its chunk"),
                             ("short.mcap", short, "cut short or malformed")):
        bad = _corrupt_first_index_entry(tmp_path, name, patch)
        with LogReader(bad) as r, pytest.raises(LogReadError, match=rf"{name.replace('.', chr(92) + '.')}: .*{msg}"):
            r.frames_at(CAM, [0])


def test_an_index_entry_pointing_at_another_channel_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "foreign.mcap"
    _foreign(path)
    raw = bytearray(path.read_bytes())
    with LogReader(path) as r:
        cam, ev = r._channel(CAM).id, r._channel("/events/x").id
        ci = next(c for c in r.summary.chunk_indexes if {cam, ev} <= set(c.message_index_offsets))
        t_cam, _ = r.read_index(ci, cam)
        _, o_ev = r.read_index(ci, ev)
        pos = int(np.flatnonzero(r.message_index(CAM)[0] == t_cam[0])[0])
        mi = ci.message_index_offsets[cam]
    struct.pack_into("<Q", raw, mi + 9 + 6 + 8, int(o_ev[0]))  # the camera's first entry -> an event record
    bad = tmp_path / "crossed.mcap"
    bad.write_bytes(bytes(raw))
    with LogReader(bad) as r, pytest.raises(LogReadError, match=r"crossed\.mcap: /camera/endoscope: the message index points"):
        r.frames_at(CAM, [pos])
