"""`ctxlog monitor --follow` on a file a simulated recorder is writing at 1 kHz."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ctxlog.analysis.features import load_track
from ctxlog.live import Monitor
from ctxlog.live.follow import follow
from ctxlog.live.record import write_annotated
from ctxlog.live.recorder import replay_growing
from ctxlog.log import LogReader, recover

from .conftest import causal_violations

KIN = ["/kinematics/left", "/kinematics/right"]


def key(v):  # type: ignore[no-untyped-def]
    return (v.start_ns, v.arm, v.parameter, v.bound, v.subtask)


def start_recorder(src: Path, dst: Path, **kw):  # type: ignore[no-untyped-def]
    out: dict = {}
    th = threading.Thread(target=lambda: out.setdefault("rep", replay_growing(src, dst, topics=KIN, **kw)))
    th.start()
    while not dst.exists():
        time.sleep(0.001)
    return th, out


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_follow_survives_a_recorder_that_dies_mid_chunk(live_model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    f1 = sample_logs / "F1_grasper_open.mcap"
    t0 = load_track(f1).t_ns[0]
    grow = tmp_path / "grow.mcap"
    th, out = start_recorder(f1, grow, speed=4.0, chunk_size=16 * 1024, crash_at_ns=int(t0) + 7_000_000_000)
    seen: list = []
    rec = follow(grow, lambda: Monitor(live_model, margin=0.0), on_alerts=lambda r, a: seen.extend(a),
                 idle_timeout_s=1.0, poll_s=0.002)
    th.join()
    assert out["rep"].crashed and not rec.ended
    # the follower read exactly the complete chunks: the salvaged file's samples
    salv = tmp_path / "salvaged.mcap"
    recover(grow, salv)
    tr, _, batch = causal_violations(live_model, salv)
    assert rec.samples == len(tr) and 6000 < len(tr) < 7100
    assert sorted(rec.monitor.violations, key=key) == sorted(batch, key=key) and batch
    assert [a.kind for a in seen].count("violation_start") == len(batch)
    before = sha(grow)
    dst = write_annotated(grow, tmp_path / "grow.annotated.mcap", rec.monitor, complete=False)
    assert sha(grow) == before  # input untouched
    with LogReader(dst) as r:
        ev = r.events("/ctxlog/violations")
        assert [(e.start_ns, e.end_ns) for e in ev] == sorted((v.start_ns, v.end_ns) for v in batch)
        assert {e.metadata["decoding"] for e in ev} == {"causal"}
        labels = r.labels("/ctxlog/subtask_causal")
        assert labels.at(tr.t_ns).tolist() == live_model.segmenter.predict_causal(tr).tolist()
        assert r.metadata()["ctxlog.annotation"]["source"].startswith("live monitor")


def run_cli(args: list[str], **kw):  # type: ignore[no-untyped-def]
    exe = Path(sys.executable).with_name("ctxlog")
    return subprocess.Popen([str(exe), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_cli_follows_a_rotated_file_and_stops_cleanly_on_ctrl_c(live_model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    model = tmp_path / "model.json"
    live_model.save(model)
    f1 = sample_logs / "F1_grasper_open.mcap"
    t0 = int(load_track(f1).t_ns[0])
    grow = tmp_path / "grow.mcap"
    # the monitor starts first and waits for the file; the recorder starts once it is following
    p = run_cli(["monitor", str(grow), "-m", str(model), "--margin", "0", "--follow", "--json"])
    assert p.stderr is not None and p.stderr.readline().startswith("following")
    th, out = start_recorder(f1, grow, speed=4.0, rotate_at_ns=t0 + 5_000_000_000, crash_at_ns=t0 + 9_000_000_000)
    th.join()
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    first = tmp_path / "grow.1.annotated.mcap"
    assert first.exists() and (tmp_path / "grow.annotated.mcap").exists()
    kinds = [line.split('"kind": "')[1].split('"')[0] for line in stdout.splitlines()]
    assert "violation_start" in kinds
    # each recording has its own annotation: the first ends at the split, the second begins there
    with LogReader(tmp_path / "grow.annotated.mcap") as r:
        v2 = r.events("/ctxlog/violations")
        l2 = r.labels("/ctxlog/subtask_causal")
    with LogReader(first) as r:
        l1 = r.labels("/ctxlog/subtask_causal")
        v1 = r.events("/ctxlog/violations")
    assert l1.t_ns[0] == t0 and l1.t_ns[-1] <= t0 + 5_000_000_000 < l2.t_ns[0] + 1
    assert all(e.start_ns >= t0 + 5_000_000_000 for e in v2) and v1 + v2
    assert out["rep"].files[0].endswith("grow.1.mcap")


def test_cli_errors(live_model, tmp_path) -> None:  # type: ignore[no-untyped-def]
    model = tmp_path / "model.json"
    live_model.save(model)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    p = run_cli(["monitor", str(bad), "-m", str(model)])
    _, err = p.communicate(timeout=60)
    assert p.returncode == 3 and "not an MCAP file" in err and "Traceback" not in err
    p = run_cli(["monitor", str(tmp_path / "missing.mcap"), "-m", str(model)])
    _, err = p.communicate(timeout=60)
    assert p.returncode == 3 and "no such file" in err
    assert sorted(os.listdir(tmp_path)) == ["bad.mcap", "model.json"]  # nothing half-written


@pytest.mark.parametrize("speed", [2.0])
def test_alerts_arrive_while_the_file_grows(live_model, sample_logs, tmp_path, speed) -> None:  # type: ignore[no-untyped-def]
    """Each violation is printed before the recorder has finished the file (no timing bound)."""
    f1 = sample_logs / "F1_grasper_open.mcap"
    grow = tmp_path / "grow.mcap"
    th, out = start_recorder(f1, grow, speed=speed, chunk_size=16 * 1024)
    sizes: list[tuple[str, int]] = []
    rec = follow(grow, lambda: Monitor(live_model, margin=0.0),
                 on_alerts=lambda r, a: sizes.extend((x.kind, grow.stat().st_size) for x in a), idle_timeout_s=2.0)
    th.join()
    assert rec.ended
    final = grow.stat().st_size
    assert any(k == "violation_start" and s < final for k, s in sizes)
