"""Write -> read round trips of the canonical log, through ctxlog's reader and Foxglove's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from ctxlog.log import Kinematics, KinLayout, LogReader, LogWriter, Topic
from ctxlog.log.schemas import KinematicsPB, file_descriptor_set_bytes

from .conftest import T0, make_kin


def test_kinematics_round_trip_exact(log_file: Path, kin: Kinematics) -> None:
    with LogReader(log_file) as r:
        back = r.kinematics(Topic.KIN_LEFT)
        meta = r.channel(Topic.KIN_LEFT).metadata
    assert np.array_equal(back.t_ns, kin.t_ns)
    for name in ("position", "orientation", "joint_positions", "grasper_angle", "position_desired"):
        assert np.array_equal(getattr(back, name), getattr(kin, name)), name
    assert back.linear_velocity is None and back.force is None
    assert meta["arm"] == "left"
    assert "position=m" in meta["units"] and "grasper_angle=rad" in meta["units"]
    assert meta["fields"] == "position,orientation,joint_positions,grasper_angle,position_desired"


def test_time_window_is_half_open(log_file: Path, kin: Kinematics) -> None:
    with LogReader(log_file) as r:
        w = r.kinematics(Topic.KIN_LEFT, start_ns=int(kin.t_ns[1000]), stop_ns=int(kin.t_ns[2000]))
        frames = list(r.frames("/camera/endoscope", T0, T0 + 10**9))
    assert len(w) == 1000 and w.t_ns[0] == kin.t_ns[1000] and w.t_ns[-1] == kin.t_ns[1999]
    assert np.array_equal(w.position, kin.position[1000:2000])
    assert len(frames) == 31  # frames 0 .. 30: 30 * 33_333_333 ns < 1 s


def test_foxglove_decoder_reads_fields(log_file: Path, kin: Kinematics) -> None:
    """mcap's protobuf decoder (as Foxglove uses) sees plottable nested fields."""
    with open(log_file, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [d.decoded_message for d in r.iter_decoded_messages(topics=[Topic.KIN_LEFT])]
        imgs = [d.decoded_message for d in r.iter_decoded_messages(topics=["/camera/endoscope"])]
    assert len(msgs) == len(kin)
    m = msgs[123]
    assert m.timestamp_ns == kin.t_ns[123]
    assert (m.position.x, m.position.y, m.position.z) == tuple(kin.position[123])
    assert m.grasper_angle == kin.grasper_angle[123]
    assert list(m.joint_positions) == list(kin.joint_positions[123])
    assert m.orientation.w == kin.orientation[123, 3]
    assert imgs[10].format == "jpeg" and imgs[10].timestamp.ToNanoseconds() == T0 + 10 * 33_333_333
    import cv2

    img = cv2.imdecode(np.frombuffer(imgs[10].data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (48, 64, 3) and abs(int(img.mean()) - 70) <= 2


def test_labels_events_metadata_attachments(log_file: Path) -> None:
    with LogReader(log_file) as r:
        lab = r.labels(Topic.LABEL_SUBTASK)
        ev = r.events(Topic.TRUTH_EVENTS)
        assert r.metadata()["ctxlog.provenance"]["trial"] == "T1"
        assert r.attachments()["note.txt"] == b"hello"
    assert lab.names[3] == "S3" and list(lab.ids) == [0, 1, 2, 3, 4, -1]
    assert lab.at(np.array([T0, T0 + 1_500_000_000, T0 - 1])).tolist() == [0, 1, -1]
    assert [s[2] for s in lab.spans()] == [0, 1, 2, 3, 4]
    assert ev[0].metadata["type"] == "block_released" and ev[0].start_ns == T0 + 2 * 10**9


def test_slow_path_for_foreign_protobuf(tmp_path: Path) -> None:
    """Messages serialized by plain protobuf (zeros omitted) decode through the fallback."""
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="other-tool")
        sid = w.register_schema("ctxlog.Kinematics", "protobuf", file_descriptor_set_bytes())
        cid = w.register_channel("/kinematics/left", "protobuf", sid, {})
        for i in range(50):
            m = KinematicsPB(timestamp_ns=T0 + i)
            m.position.x = 0.0 if i % 2 else 0.001 * i  # zero is omitted on the wire
            m.position.y = 0.5
            m.grasper_angle = 1.0
            w.add_message(cid, T0 + i, m.SerializeToString(), T0 + i)
        w.finish()
    with LogReader(path) as r:
        k = r.kinematics("/kinematics/left")
    assert len(k) == 50 and k.position[1, 0] == 0.0 and k.position[2, 0] == pytest.approx(0.002)
    assert (k.position[:, 1] == 0.5).all()


def test_blocks_stream_into_one_channel(tmp_path: Path) -> None:
    k = make_kin(25_000, seed=3)
    path = tmp_path / "blocks.mcap"
    with LogWriter(path, chunk_size=64 * 1024) as w:
        for s in range(0, len(k), 7000):
            w.write_kinematics(Topic.KIN_LEFT, k.select(slice(s, s + 7000)))
    with LogReader(path) as r:
        back = r.kinematics(Topic.KIN_LEFT)
        assert r.channel(Topic.KIN_LEFT).count == 25_000
        assert len(r.summary.chunk_indexes) > 10
    assert np.array_equal(back.position, k.position) and np.array_equal(back.t_ns, k.t_ns)


def test_scalars_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    t = T0 + np.arange(300) * 33_333_333
    v = np.linspace(0, 1, 300)
    with LogWriter(path) as w:
        w.write_scalars("/ctxlog/ssim/endoscope", t, v, {"unit": "1"})
    with LogReader(path) as r:
        tt, vv = r.scalars("/ctxlog/ssim/endoscope")
    assert np.array_equal(tt, t) and np.array_equal(vv, v)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), joints=st.integers(1, 20),
       fields=st.sets(st.sampled_from(["orientation", "joint_positions", "grasper_angle",
                                       "linear_velocity", "force", "joint_velocities"])),
       seed=st.integers(0, 2**16))
def test_layout_encode_decode_property(n: int, joints: int, fields: set[str], seed: int) -> None:
    rng = np.random.default_rng(seed)
    kw = {f: rng.normal(size=(n, joints) if "joint" in f else (n, 4) if f == "orientation"
                        else (n,) if f == "grasper_angle" else (n, 3)) for f in fields}
    k = Kinematics(t_ns=rng.integers(0, 2**62, n), position=rng.normal(size=(n, 3)), **kw)
    layout = KinLayout.build(k.present, k.n_joints)
    rows = layout.encode(k)
    assert layout.matches(rows)
    back = layout.decode(rows)
    for f in k.present:
        assert np.array_equal(getattr(back, f), getattr(k, f))
    assert np.array_equal(back.t_ns, k.t_ns)
    # each row is a valid protobuf message with the same content
    m = KinematicsPB.FromString(rows[0].tobytes())
    assert m.position.x == k.position[0, 0] and m.timestamp_ns == k.t_ns[0]


def test_writer_is_atomic_and_refuses_overwrite(tmp_path: Path, kin: Kinematics) -> None:
    path = tmp_path / "a.mcap"
    with pytest.raises(RuntimeError), LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin)
        raise RuntimeError("crash mid-write")
    assert not path.exists() and not list(tmp_path.iterdir())
    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin)
    from ctxlog.log import LogWriteError

    with pytest.raises(LogWriteError, match="exists"):
        LogWriter(path).open()


def test_background_sync_keeps_every_record(tmp_path: Path, kin: Kinematics, monkeypatch: pytest.MonkeyPatch) -> None:
    """``sync_in_background`` fsyncs the prefix on a thread while writing goes on; close() waits
    for it and syncs the rest, so the file is whole (and an abort still leaves nothing)."""
    import os

    synced: list[int] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append(os.fstat(fd).st_size)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    path = tmp_path / "a.mcap"
    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin)
        w.sync_in_background()
        w.write_events(Topic.TRUTH_EVENTS, [(T0, T0, {"type": "x"})])
        w.write_kinematics(Topic.KIN_RIGHT, kin)
    assert len(synced) == 2 and 0 < synced[0] < synced[1] == path.stat().st_size
    with LogReader(path) as r:
        assert len(r.kinematics(Topic.KIN_LEFT)) == len(r.kinematics(Topic.KIN_RIGHT)) == len(kin)
        assert [e.metadata for e in r.events(Topic.TRUTH_EVENTS)] == [{"type": "x"}]
    with pytest.raises(RuntimeError), LogWriter(tmp_path / "b.mcap") as w:
        w.write_kinematics(Topic.KIN_LEFT, kin)
        w.sync_in_background()
        raise RuntimeError("crash after a sync")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap"]


def test_replacing_a_file_frees_it_and_leaves_nothing_behind(tmp_path: Path, kin: Kinematics) -> None:
    """Overwriting an output links the old file aside, renames, and unlinks it on a thread."""
    import threading

    path = tmp_path / "a.mcap"
    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin)
    old_inode = path.stat().st_ino
    with LogWriter(path, overwrite=True) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin.select(slice(0, 10)))
    for t in threading.enumerate():
        if t.name == "ctxlog-free-replaced":
            t.join()
    assert [p.name for p in tmp_path.iterdir()] == ["a.mcap"]
    assert path.stat().st_ino != old_inode
    with LogReader(path) as r:
        assert len(r.kinematics(Topic.KIN_LEFT)) == 10


def test_frames_get_chunks_of_their_own_stored_as_they_compress(tmp_path: Path) -> None:
    """Frames that zstd cannot shrink by 10% (entropy-coded JPEG) are stored uncompressed, small
    repetitive ones compressed; either way each chunk holds one camera and reads back whole."""
    import cv2

    rng = np.random.default_rng(4)
    noisy = [cv2.imencode(".jpg", rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))[1].tobytes()
             for _ in range(40)]
    flat = [cv2.imencode(".jpg", np.full((24, 32, 3), i % 250, np.uint8))[1].tobytes() for i in range(40)]
    path = tmp_path / "v.mcap"
    with LogWriter(path, chunk_size=1 << 16) as w:
        for i in range(40):
            w.add_frame("/camera/noisy", T0 + i * 33_333_333, noisy[i])
            w.add_frame("/camera/flat", T0 + i * 33_333_333, flat[i])
        w.write_events(Topic.TRUTH_EVENTS, [(T0, T0, {"type": "x"})])
    with LogReader(path) as r:
        comp = {}
        for ci in r.summary.chunk_indexes:
            topics = {r.summary.channels[c].topic for c in ci.message_index_offsets}
            if any(t.startswith("/camera/") for t in topics):
                assert len(topics) == 1
                comp.setdefault(topics.pop(), set()).add(ci.compression)
        assert comp == {"/camera/noisy": {""}, "/camera/flat": {"zstd"}}
        assert [f.data for f in r.frames("/camera/noisy")] == noisy
        assert [f.data for f in r.frames("/camera/flat")] == flat
        assert len(r.summary.chunk_indexes) > 3  # several noisy chunks of ~64 KiB
