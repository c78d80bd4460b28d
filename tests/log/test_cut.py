"""`ctxlog cut`: windows by time, by subtask or gesture, around a violation; the output is a valid
log (mcap's readers with CRCs checked, Rerun's `mcap check`, Foxglove's @mcap/core reader)."""

from __future__ import annotations

import collections
import hashlib
import json
import subprocess
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, SeekingReader
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, EXIT_OUTPUT, EXIT_USAGE, InputError
from ctxlog.log import LogReader
from ctxlog.log.cut import parse_duration, parse_time
from tests.viewers.conftest import FAILURE_S, SUBTASKS, T0, VIOLATION_S, write_log
from viewers.screenshot import rerun_executable

from .test_foxglove_js import foxglove_tool  # noqa: F401  (fixture: Foxglove's reader, via node)

SCALE = 7.2  # a 72 s log: several chunks per channel, so whole chunks survive a cut


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("cut") / "long.mcap", annotated=True, scale=SCALE)


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("cut") / "short.mcap", annotated=True)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _cli(*args: str) -> tuple[int, str, dict | None]:
    res = CliRunner().invoke(app, ["cut", *args])
    doc = json.loads(res.stdout) if res.exit_code == 0 and "--json" in args else None
    return res.exit_code, res.output, doc


def _all_messages(path: Path) -> list[tuple[str, int]]:
    """(topic, log_time) of every message, read twice: indexed, and streamed with CRC checks."""
    with open(path, "rb") as f:
        r = SeekingReader(f, validate_crcs=True)
        seek = [(ch.topic, m.log_time) for _, ch, m in r.iter_messages(log_time_order=False)]
        summary = r.get_summary()
    with open(path, "rb") as f:
        stream = [(ch.topic, m.log_time) for _, ch, m in
                  NonSeekingReader(f, validate_crcs=True).iter_messages()]
    assert sorted(seek) == sorted(stream)
    st = summary.statistics
    assert st.message_count == len(seek)
    assert st.message_start_time == min(t for _, t in seek) and st.message_end_time == max(t for _, t in seek)
    per = collections.Counter(topic for topic, _ in seek)
    assert {summary.channels[c].topic: n for c, n in st.channel_message_counts.items() if n} == dict(per)
    return seek


def test_parse_time_and_duration() -> None:
    assert parse_time("12.5", T0) == parse_time("12.5s", T0) == parse_time("12500ms", T0) == T0 + 12_500_000_000
    assert parse_time("1700000000123456789", T0) == parse_time("1700000000123456789ns", T0) == 1700000000123456789
    assert parse_duration("2") == parse_duration("2s") == parse_duration("2000ms") == 2_000_000_000
    with pytest.raises(InputError, match="expected seconds from the log start"):
        parse_time("ten", T0, what="--start")
    with pytest.raises(InputError, match="duration >= 0"):
        parse_duration("-1s")


def test_cut_time_window_keeps_everything_valid(long_log: Path, tmp_path: Path) -> None:
    before = _sha(long_log)
    out = tmp_path / "cut.mcap"
    a, b = 24.0, 50.0  # kinematic chunks hold 12.05 s each: two of each arm lie inside
    code, text, rep = _cli(str(long_log), "-o", str(out), "--start", str(a), "--end", str(b), "--json")
    assert code == 0, text
    assert _sha(long_log) == before and not (tmp_path / "cut.mcap.part").exists()
    assert rep["chunks_copied"] > 0 and rep["chunks_repacked"] > 0  # whole chunks survive as bytes
    lo, hi = T0 + round(a * 1e9), T0 + round(b * 1e9) + 1
    assert (rep["start_ns"], rep["stop_ns"]) == (lo, hi)

    msgs = _all_messages(out)
    with LogReader(long_log) as src, LogReader(out) as dst:
        assert dst.topics == src.topics  # every channel, even those with nothing in the window
        assert dst.attachments() == src.attachments()
        meta = {m.name: m.metadata for m in dst.mcap.iter_metadata()}
        assert {m.name for m in src.mcap.iter_metadata()} | {"ctxlog.cut"} == set(meta)
        assert meta["ctxlog.cut"]["start_ns"] == str(lo) and meta["ctxlog.cut"]["stop_ns"] == str(hi)
        for topic in src.topics:
            t = src.message_times(topic)
            want = int(((t >= lo) & (t < hi)).sum())
            got = [m for m in msgs if m[0] == topic]
            carried = rep["carried"].get(topic, 0)
            assert len(got) == want + carried, topic
            assert all(lo <= tt < hi for _, tt in got), topic
        # the subtask in force at 24 s (ground truth: 2.9 * 7.2 = 20.9 s .. 6.1 * 7.2 = 43.9 s) starts the track
        lb = dst.labels("/labels/subtask")
        assert lb.t_ns[0] == lo and lb.ids[0] == 2 and lb.names[2] == SUBTASKS[2]
        k = dst.kinematics("/kinematics/left")
        assert k.t_ns[0] >= lo and k.t_ns[-1] < hi and len(k) == int(b - a) * 500 + 1
    exe = rerun_executable()
    if exe is not None:  # Rerun's own structural and timeline check of the MCAP
        res = subprocess.run([exe, "mcap", "check", str(out)], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0 and "PROBLEM" not in res.stdout, res.stdout


def test_cut_passes_foxglove_reader(foxglove_tool: Path, long_log: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "fox.mcap"
    assert _cli(str(long_log), "-o", str(out), "--start", "30", "--end", "50")[0] == 0
    res = subprocess.run(["node", str(foxglove_tool / "check.mjs"), str(out)], check=True,
                         capture_output=True, text=True, timeout=120)
    fox = json.loads(res.stdout)
    counts = collections.Counter(topic for topic, _ in _all_messages(out))
    assert {t: v["count"] for t, v in fox.items()} == dict(counts)
    assert fox["/kinematics/left"]["first"]["position"]["x"] != 0.0
    assert fox["/labels/subtask"]["first"]["name"] == SUBTASKS[2]  # carried to the window start


def test_cut_subtask_and_gesture(short_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "sub.mcap"
    code, text, rep = _cli(str(short_log), "-o", str(out), "--subtask", "grabbing the block", "--json")
    assert code == 0, text
    # the ground-truth span of subtask 2: 2.9 s .. 6.1 s (the track of conftest.write_log)
    assert (rep["start_s"], rep["stop_s"]) == (pytest.approx(2.9), pytest.approx(6.1))
    assert "/labels/subtask" in rep["reason"]
    with LogReader(out) as r:
        assert r.labels("/labels/subtask").ids.tolist()[0] == 2
        assert r.labels("/ctxlog/subtask").ids.tolist()[0] == 1  # ctxlog's offline track: still 1 at 2.9 s
    code, text, _ = _cli(str(short_log), "-o", str(tmp_path / "x.mcap"), "--gesture", "G12")
    assert code == EXIT_INPUT and "no subtask or gesture named 'G12'" in text and "Reaching" in text
    assert not (tmp_path / "x.mcap").exists()
    code, text, _ = _cli(str(short_log), "-o", str(tmp_path / "x.mcap"), "--subtask", "Reaching",
                         "--occurrence", "3")
    assert code == EXIT_INPUT and "--occurrence must be 1..1" in text


def test_cut_around_violation(short_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "around.mcap"
    code, text, rep = _cli(str(short_log), "-o", str(out), "--around", "1", "--pad", "100ms", "--json")
    assert code == 0, text
    assert rep["start_s"] == pytest.approx(VIOLATION_S[0] - 0.1)
    assert rep["stop_s"] == pytest.approx(VIOLATION_S[1] + 0.1, abs=1e-8)
    with LogReader(out) as r:
        viols = r.events("/ctxlog/violations")
        assert [v.metadata["parameter"] for v in viols] == ["z"]  # the causal one at 7.0 s is outside
        assert not r.events("/ctxlog/failures")  # at 8.0 s, outside too
    code, text, rep = _cli(str(short_log), "-o", str(tmp_path / "c.mcap"), "--around", "1", "--path",
                           "causal", "--pad", "1", "--json")
    assert code == 0 and rep["start_s"] == pytest.approx(6.0) and rep["stop_s"] == pytest.approx(8.2, abs=1e-8)
    with LogReader(tmp_path / "c.mcap") as r:
        # the failure at 8.0 s is inside this window
        assert [f.start_ns for f in r.events("/ctxlog/failures")] == [T0 + round(FAILURE_S * 1e9)]
    code, text, _ = _cli(str(short_log), "-o", str(tmp_path / "y.mcap"), "--around", "5")
    assert code == EXIT_INPUT and "1 offline violation(s)" in text


def test_cut_errors(short_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "e.mcap"
    code, text, _ = _cli(str(short_log), "-o", str(out), "--start", "1", "--around", "1")
    assert code == EXIT_USAGE and "choose one window" in text
    code, text, _ = _cli(str(short_log), "-o", str(out), "--start", "50", "--end", "60")
    assert code == EXIT_INPUT and "holds no message" in text
    code, text, _ = _cli(str(short_log), "-o", str(out))
    assert code == EXIT_INPUT and "no window given" in text
    assert _cli(str(short_log), "-o", str(out), "--end", "1")[0] == 0
    code, text, _ = _cli(str(short_log), "-o", str(out), "--end", "1")
    assert code == EXIT_OUTPUT and "--force" in text
    assert _cli(str(short_log), "-o", str(out), "--end", "2", "-f")[0] == 0


def test_ctrl_c_leaves_no_part_file(short_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import ctxlog.log.cut as cut_mod

    def interrupted(*args: object, **kwargs: object) -> bytes:
        raise KeyboardInterrupt

    monkeypatch.setattr(cut_mod, "encode_label", interrupted)  # while the window's start state is written
    out = tmp_path / "int.mcap"
    code, text, _ = _cli(str(short_log), "-o", str(out), "--start", "4", "--end", "5")
    assert code == 130 and "interrupted" in text
    assert list(tmp_path.iterdir()) == []  # neither int.mcap nor int.mcap.part
