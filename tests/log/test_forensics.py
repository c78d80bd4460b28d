"""Truncated and foreign files, `info`, `recover` and the rewriter."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, EXIT_TRUNCATED
from ctxlog.log import (
    LogReader,
    LogWriter,
    NotMcapError,
    Topic,
    TruncatedLogError,
    inspect_log,
    recover,
    rewrite,
)

from .conftest import T0, make_kin

runner = CliRunner()


def _truncate(src: Path, dst: Path, frac: float) -> None:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * frac)])


def test_truncated_file_is_diagnosed_and_recovered(tmp_path: Path, log_file: Path) -> None:
    bad = tmp_path / "crashed.mcap"
    _truncate(log_file, bad, 0.6)
    before = bad.read_bytes()
    with pytest.raises(TruncatedLogError, match="ctxlog recover"):
        LogReader(bad).open()
    res = runner.invoke(app, ["info", str(bad)])
    assert res.exit_code == EXIT_TRUNCATED and "truncated" in res.output
    out = tmp_path / "recovered.mcap"
    rep = recover(bad, out)
    assert bad.read_bytes() == before  # input untouched
    assert rep.messages > 0 and rep.last_good_ns is not None
    with LogReader(out) as r:
        k = r.kinematics(Topic.KIN_LEFT)
        n_saved = sum(c.count for c in r.channels())
    assert n_saved == rep.messages
    full = make_kin(5000)
    # what was saved is an exact prefix of the original samples
    assert 0 < len(k) <= 5000 and np.array_equal(k.position, full.position[: len(k)])
    res = runner.invoke(app, ["recover", str(bad), str(tmp_path / "r2.mcap")])
    assert res.exit_code == 0 and "recovered" in res.output and "last good timestamp" in res.output
    res = runner.invoke(app, ["recover", str(bad), str(tmp_path / "r3.mcap"), "--json"])
    doc = json.loads(res.output)
    assert res.exit_code == 0 and doc["messages"] == rep.messages and doc["last_good_ns"] == rep.last_good_ns
    assert doc["per_topic"] == rep.per_topic and doc["lost_messages"] == 0


def test_not_mcap_and_missing(tmp_path: Path) -> None:
    junk = tmp_path / "notes.mcap"
    junk.write_text("time,x\n1,2\n")
    with pytest.raises(NotMcapError, match="not an MCAP file"):
        LogReader(junk).open()
    res = runner.invoke(app, ["info", str(junk)])
    assert res.exit_code == EXIT_INPUT and "not an MCAP file" in res.output
    res = runner.invoke(app, ["info", str(tmp_path / "nope.mcap")])
    assert res.exit_code == EXIT_INPUT and "no such file" in res.output
    res = runner.invoke(app, ["recover", str(junk), str(tmp_path / "o.mcap")])
    assert res.exit_code == EXIT_INPUT


def test_info_counts_rates_gaps_and_clock(tmp_path: Path) -> None:
    k = make_kin(3000)
    # a 250 ms gap after sample 1000, a duplicated stamp and a backwards stamp near the end
    t = k.t_ns.copy()
    t[1000:] += 250_000_000
    t[2000] = t[1999]
    t[2500], t[2501] = t[2501], t[2500]
    k.t_ns = t
    path = tmp_path / "gappy.mcap"
    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, k)
        w.write_scalars("/old_clock", np.arange(10) * 1_000_000, np.zeros(10))
    info = inspect_log(path)
    ch = {c.topic: c for c in info.channels}
    c = ch[Topic.KIN_LEFT]
    assert c.count == 3000
    assert c.largest_gap_s == pytest.approx(0.251, abs=1e-9)
    assert c.largest_gap_at_ns == T0 + 999 * 1_000_000
    assert c.duplicated == 1 and c.non_monotonic == 1
    assert c.rate_hz == pytest.approx(2999 / ((t.max() - t.min()) / 1e9))
    assert ch["/old_clock"].before_2000 == 10
    assert any("before 2000" in w for w in info.warnings)
    res = runner.invoke(app, ["info", "--json", str(path)])
    assert res.exit_code == 0 and '"duplicated": 1' in res.output
    # warnings speak the table's time (s from the log's first message), not epoch ns
    only = tmp_path / "gappy_kin.mcap"
    with LogWriter(only) as w:
        w.write_kinematics(Topic.KIN_LEFT, k)
        w.write_scalars("/ctxlog/sparse", t[::500], np.zeros(len(t[::500])))  # written per event
    warn = inspect_log(only).warnings
    assert any(x.startswith(f"{Topic.KIN_LEFT}: gap of 0.251 s") and x.endswith("at 0.999 s") for x in warn), warn
    assert not any(x.startswith("/ctxlog/sparse") for x in warn)


def test_info_alignment(log_file: Path) -> None:
    info = inspect_log(log_file)
    al = next(a for a in info.alignment if a["kinematics"] == Topic.KIN_LEFT)
    assert al["frames"] == 150 and al["start_offset_s"] == 0.0
    assert al["end_offset_s"] == pytest.approx((149 * 33_333_333 - 4999 * 1_000_000) / 1e9)
    assert al["max_nearest_sample_s"] <= 0.0005
    res = runner.invoke(app, ["info", str(log_file)])
    assert res.exit_code == 0 and "/kinematics/left" in res.output and "sync /camera/endoscope" in res.output


def test_rewrite_adds_replaces_and_keeps(tmp_path: Path, log_file: Path) -> None:
    a = tmp_path / "a.mcap"
    t = T0 + np.arange(100) * 33_333_333
    st = rewrite(log_file, a, add=lambda w: w.write_scalars("/ctxlog/ssim/endoscope", t, np.ones(100)))
    assert st["chunks_repacked"] == 0 and st["chunks_copied"] > 0
    b = tmp_path / "b.mcap"
    st = rewrite(a, b, drop=lambda tp: tp.startswith("/ctxlog/"),
                 add=lambda w: w.write_scalars("/ctxlog/ssim/endoscope", t[:10], np.zeros(10)))
    with LogReader(log_file) as r0, LogReader(b) as r:
        assert r.metadata() == r0.metadata() and r.attachments() == r0.attachments()
        assert np.array_equal(r.kinematics(Topic.KIN_LEFT).position, r0.kinematics(Topic.KIN_LEFT).position)
        assert len(list(r.frames("/camera/endoscope"))) == 150
        tt, vv = r.scalars("/ctxlog/ssim/endoscope")
        assert len(tt) == 10 and (vv == 0).all()
        assert r.channel("/ctxlog/ssim/endoscope").count == 10
        assert sorted(c.topic for c in r.channels()) == sorted(
            [c.topic for c in r0.channels()] + ["/ctxlog/ssim/endoscope"])
    with pytest.raises(Exception, match="overwrite the input"):
        rewrite(b, b)
