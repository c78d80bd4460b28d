"""Issue 14, items 1 and 3: damaged chunks are detected on every read, named by file, channel and
offset, refused by annotate (exit 3) unless --salvage, skipped and counted by recover; no reader
lets a zstd, protobuf or struct error escape."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT
from ctxlog.log import (
    DamagedChunkError,
    LogReader,
    LogReadError,
    LogWriter,
    Topic,
    inspect_log,
    recover,
)

from . import mutate

runner = CliRunner()
LEFT = "/kinematics/left"


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def annotate(log: Path, model: Path, out: Path, *extra: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["annotate", str(log), "-m", str(model), "-o", str(out), "--no-vision",
                               "--json", *extra])


def test_stale_crc_is_refused_not_analysed(f1_plain: Path, model_file: Path, tmp_path: Path) -> None:
    bad, c = mutate.stale_crc_edit(f1_plain, tmp_path / "stale.mcap", LEFT)
    with LogReader(bad) as r:
        assert r.has(LEFT)
        with pytest.raises(DamagedChunkError) as ei:
            r.kinematics(LEFT)
    assert ei.value.offset == c.offset and ei.value.topics == (LEFT,) and "CRC mismatch" in ei.value.reason
    before = sha(bad)
    res = annotate(bad, model_file, tmp_path / "out.mcap")
    assert res.exit_code == EXIT_INPUT, res.output
    assert f"byte offset {c.offset}" in res.output and "ctxlog recover" in res.output and LEFT in res.output
    assert not (tmp_path / "out.mcap").exists() and not list(tmp_path.glob("*.part"))
    assert sha(bad) == before


def test_salvage_analyses_the_intact_part_and_names_the_gap(f1_plain: Path, model_file: Path,
                                                            tmp_path: Path) -> None:
    bad, c = mutate.stale_crc_edit(f1_plain, tmp_path / "stale.mcap", LEFT)
    res = annotate(bad, model_file, tmp_path / "out.mcap", "--salvage")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    dq = doc["data_quality"]
    assert dq["chunks_lost"] == 1 and dq["messages_lost"] == c.messages == dq["messages_lost_per_topic"][LEFT]
    assert dq["gaps"][0]["offset"] == c.offset and doc["input"] == str(bad)
    with LogReader(tmp_path / "out.mcap") as r:
        dmg = r.metadata()["ctxlog.damage"]
        assert dmg["messages_lost"] == str(c.messages)
        assert len(r.message_times(LEFT)) == len(LogReader(f1_plain).open().message_times(LEFT)) - c.messages
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ctxlog-salvage")]
    # an intact log with --salvage: no data-quality finding
    res = annotate(f1_plain, model_file, tmp_path / "ok.mcap", "--salvage")
    assert res.exit_code == 0 and "data_quality" not in json.loads(res.stdout)


def test_flipped_zstd_byte_that_still_decompresses(sample_logs: Path, model_file: Path, tmp_path: Path) -> None:
    src = sample_logs / "F1_grasper_open.mcap"
    c = mutate.first_chunk(src, LEFT)
    bad = mutate.flip(src, tmp_path / "flip.mcap", c.data_at + c.data_len // 2)
    res = annotate(bad, model_file, tmp_path / "out.mcap")
    assert res.exit_code == EXIT_INPUT and "damaged chunk" in res.output, res.output
    res = runner.invoke(app, ["info", "--json", str(bad)])
    assert res.exit_code == EXIT_INPUT
    doc = json.loads(res.stdout)
    assert [d["offset"] for d in doc["chunks"]["damaged"]] == [c.offset]
    assert doc["chunks"]["damaged"][0]["topics"] == [LEFT]
    assert any("damaged chunk" in w for w in doc["warnings"])
    res = runner.invoke(app, ["info", str(src)])
    assert res.exit_code == 0 and "damaged 0" in res.output


def test_info_says_when_crcs_were_not_computed(f1_plain: Path, tmp_path: Path) -> None:
    c = mutate.first_chunk(f1_plain, LEFT)
    bad = mutate.patched(f1_plain, tmp_path / "nocrc.mcap", {c.crc_at: bytes(4)})
    info = inspect_log(bad)
    assert info.chunks is not None and info.chunks.crc_not_computed == 1 and not info.chunks.damaged
    assert info.chunks.crc_checked == info.chunks.chunks - 1
    assert any("CRC 0 = not computed" in w for w in info.warnings)


def test_recover_skips_damaged_chunks_and_counts_what_it_lost(f1_small: Path, tmp_path: Path) -> None:
    c = mutate.chunks(f1_small)[2]
    bad = mutate.patched(f1_small, tmp_path / "garbage.mcap", {c.data_at: b"\xff" * 64})  # zstd garbage
    before = sha(bad)
    rep = recover(bad, tmp_path / "rec.mcap")
    assert rep.bad_chunks == 1 and rep.lost_messages == c.messages
    assert rep.lost[0].offset == c.offset and set(rep.lost_per_topic()) == set(c.topics)
    with LogReader(f1_small) as r0, LogReader(tmp_path / "rec.mcap") as r1:
        for t in c.topics:
            assert len(r1.message_times(t)) == len(r0.message_times(t)) - c.messages
    assert sha(bad) == before
    res = runner.invoke(app, ["recover", str(bad), str(tmp_path / "rec2.mcap")])
    assert res.exit_code == 0 and f"lost {c.messages} messages" in res.output


@pytest.mark.parametrize("how", ["zstd-garbage", "index-past-end", "compression-name"])
def test_readers_raise_ctxlog_errors_only(f1_small: Path, tmp_path: Path, how: str) -> None:
    c = mutate.first_chunk(f1_small, LEFT)
    if how == "zstd-garbage":
        bad = mutate.patched(f1_small, tmp_path / "b.mcap", {c.data_at: b"\x00" * 32})
    elif how == "compression-name":
        bad = mutate.patched(f1_small, tmp_path / "b.mcap", {c.crc_at + 8: b"\xff\xfe\xfd\xfc"})
    else:  # the chunk index in the summary points beyond the end of the file
        buf = f1_small.read_bytes()
        at = buf.rindex(struct.pack("<Q", c.offset))
        bad = mutate.patched(f1_small, tmp_path / "b.mcap", {at: struct.pack("<Q", len(buf) + 10)})
        bad = _fix_summary_crc(bad)
    with LogReader(bad) as r, pytest.raises(LogReadError) as ei:
        r.kinematics(LEFT)
    assert str(bad) in str(ei.value)
    for cmd in (["info", str(bad)], ["info", "--json", str(bad)], ["recover", str(bad), str(tmp_path / "r.mcap")]):
        res = runner.invoke(app, cmd)
        assert res.exit_code in (0, 3, 4), (cmd, res.output)
        assert "internal error" not in res.output and "Traceback" not in res.output


def _fix_summary_crc(path: Path) -> Path:
    """Recompute the footer's summary CRC after an edit of the summary (as a tool would)."""
    import zlib

    buf = bytearray(path.read_bytes())
    foot = len(buf) - 8 - 29
    start = struct.unpack_from("<Q", buf, foot + 9)[0]
    struct.pack_into("<I", buf, foot + 25, zlib.crc32(bytes(buf[start:foot + 25])))
    path.write_bytes(bytes(buf))
    return path


def test_summary_damage_is_named(f1_small: Path, tmp_path: Path) -> None:
    buf = f1_small.read_bytes()
    start = struct.unpack_from("<Q", buf, len(buf) - 8 - 29 + 9)[0]
    bad = mutate.flip(f1_small, tmp_path / "s.mcap", start + 40)
    res = runner.invoke(app, ["info", str(bad)])
    assert res.exit_code == EXIT_INPUT and "summary section" in res.output and "CRC mismatch" in res.output


def test_json_channel_named_like_kinematics(tmp_path: Path) -> None:
    p = tmp_path / "json.mcap"
    with LogWriter(p) as w:
        sid = w.register_schema("ctxlog.Kinematics", "jsonschema", b"{}")
        cid = w.register_channel(LEFT, "json", sid, {})
        for i in range(20):
            w.writer.add_message(cid, 10**18 + i * 10**6, b'{"x": 1}', 10**18 + i * 10**6)
    with LogReader(p) as r, pytest.raises(LogReadError, match="expected protobuf"):
        r.kinematics(LEFT)


def test_metadata_record_with_a_huge_length(tmp_path: Path, log_with_metadata: Path) -> None:
    buf = log_with_metadata.read_bytes()
    at = buf.index(b"\x0c", buf.index(b"provenance") - 40)  # Metadata opcode before the name
    while struct.unpack_from("<I", buf, at + 9)[0] != len("ctxlog.provenance"):
        at = buf.index(b"\x0c", at + 1)
    bad = mutate.patched(log_with_metadata, tmp_path / "m.mcap", {at + 1: struct.pack("<Q", 1 << 60)})
    for cmd in (["info", "--json", str(bad)], ["info", str(bad)]):
        res = runner.invoke(app, cmd)
        assert res.exit_code == EXIT_INPUT and "metadata" in res.output and "internal" not in res.output, res.output


@pytest.fixture
def log_with_metadata(tmp_path: Path) -> Path:
    import numpy as np

    from ctxlog.log import Kinematics

    p = tmp_path / "meta.mcap"
    n = 200
    kin = Kinematics(t_ns=10**18 + np.arange(n, dtype=np.int64) * 10**6, position=np.zeros((n, 3)))
    with LogWriter(p) as w:
        w.write_kinematics(Topic.kinematics("left"), kin)
        w.writer.add_metadata("ctxlog.provenance", {"source": "test"})
    return p


def test_recover_refuses_a_directory(tmp_path: Path) -> None:
    res = runner.invoke(app, ["recover", str(tmp_path), str(tmp_path / "x.mcap")])
    assert res.exit_code == EXIT_INPUT and "is a directory" in res.output
    assert not (tmp_path / "x.mcap").exists()
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_review_refuses_damaged_kinematics_unless_salvage(f1_plain: Path, tmp_path: Path) -> None:
    bad, c = mutate.stale_crc_edit(f1_plain, tmp_path / "stale.mcap", LEFT)
    out = tmp_path / "r.rrd"
    res = runner.invoke(app, ["review", str(bad), "-o", str(out), "--no-video"])
    assert res.exit_code == EXIT_INPUT and "ctxlog recover" in res.output and not out.exists(), res.output
    res = runner.invoke(app, ["review", str(bad), "-o", str(out), "--no-video", "--salvage", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert any(f"{c.messages} messages lost" in w for w in doc["warnings"])
    assert doc["recording_id"] == "stale" and out.is_file()


def test_annotate_on_a_huge_metadata_length_is_refused_like_info(log_with_metadata: Path, tmp_path: Path) -> None:
    """The same damaged record gives the same answer in every command (it once failed only in info)."""
    from ctxlog.log import rewrite

    buf = log_with_metadata.read_bytes()
    at = buf.index(b"\x0c", buf.index(b"provenance") - 40)
    while struct.unpack_from("<I", buf, at + 9)[0] != len("ctxlog.provenance"):
        at = buf.index(b"\x0c", at + 1)
    bad = mutate.patched(log_with_metadata, tmp_path / "m.mcap", {at + 1: struct.pack("<Q", 1 << 60)})
    with pytest.raises(LogReadError, match="metadata"):
        rewrite(bad, tmp_path / "copy.mcap")
    assert not (tmp_path / "copy.mcap").exists() and not list(tmp_path.glob("*.part"))


def test_salvage_of_a_truncated_log_says_it_was_cut_short(f1_small: Path, model_file: Path, tmp_path: Path) -> None:
    data = f1_small.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    res = annotate(cut, model_file, tmp_path / "plain.mcap")
    assert res.exit_code == 4 and "ctxlog recover" in res.output
    res = annotate(cut, model_file, tmp_path / "out.mcap", "--salvage")
    assert res.exit_code == 0, res.output
    dq = json.loads(res.stdout)["data_quality"]
    assert dq["truncated"] and dq["code"] == "truncated-log-salvaged" and 0 < dq["stopped_at_byte"] < len(data)
    with LogReader(f1_small) as r:
        t_end = r.end_ns
    assert dq["last_good_ns"] < t_end
