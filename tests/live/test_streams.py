"""--foxglove and --rerun: a client on loopback receives the monitor's alerts."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from ctxlog.live import Monitor

from .conftest import causal_violations
from .wsclient import WsClient


def alerts_of(live_model, sample_logs):  # type: ignore[no-untyped-def]
    tr, _, _ = causal_violations(live_model, sample_logs / "F1_grasper_open.mcap")
    mon = Monitor(live_model, margin=0.0)
    out = []
    for i in range(0, len(tr), 500):
        out.append(({a: k.select(slice(i, i + 500)) for a, k in tr.arms.items()},
                    mon.update({a: k.select(slice(i, i + 500)) for a, k in tr.arms.items()})))
    return mon, [*out, ({}, mon.finish())]


def test_foxglove_client_receives_the_alerts(live_model, sample_logs) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("foxglove", reason="the foxglove extra is not installed (pip install 'ctxlog[foxglove]')")
    from ctxlog.live.streams import FoxgloveStream

    mon, blocks = alerts_of(live_model, sample_logs)
    fs = FoxgloveStream(port=0)
    try:
        c = WsClient("127.0.0.1", fs.port)
        chans: dict[int, str] = {}
        fs.alerts([])  # channels exist before the client subscribes
        deadline = time.monotonic() + 10
        while "/ctxlog/alert_events" not in chans.values() and time.monotonic() < deadline:
            op, data = c.recv()
            if op == 1:
                doc = json.loads(data)
                if doc.get("op") == "advertise":
                    chans.update({ch["id"]: ch["topic"] for ch in doc["channels"]})
        sub = {topic: cid for cid, topic in chans.items()}
        c.send_json({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": sub["/ctxlog/alert_events"]},
                                                          {"id": 2, "channelId": sub["/ctxlog/alerts"]}]})
        time.sleep(0.3)  # the subscription reaches the server
        sent = [a for _, al in blocks for a in al]
        for arms, al in blocks:
            if arms:
                fs.kinematics(arms, mon.subtask, 1000.0)
            fs.alerts(al)
        got, logs = [], 0
        while len(got) < len(sent):
            op, data = c.recv()
            if op == 2 and data[0] == 0x01:
                sid, _t = struct.unpack_from("<IQ", data, 1)
                if sid == 1:
                    got.append(json.loads(data[13:]))
                elif sid == 2:
                    logs += 1
        assert [(g["kind"], g["t_ns"]) for g in got] == [(a.kind, a.t_ns) for a in sent]
        assert "violation_start" in {g["kind"] for g in got} and logs >= 1
        c.close()
    finally:
        fs.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_rerun_viewer_proxy_receives_the_alerts(live_model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("rerun", reason="the rerun extra is not installed (pip install 'ctxlog[rerun]')")
    exe = Path(sys.executable).with_name("rerun")
    if not exe.exists() and shutil.which("rerun") is None:
        pytest.skip("the rerun CLI (shipped with rerun-sdk) is not on PATH")
    from rerun.chunk import RrdReader

    from ctxlog.live.streams import RerunStream

    port = free_port()
    rrd = tmp_path / "received.rrd"
    # its own process group: the `rerun` entry point starts the viewer binary as a child
    srv = subprocess.Popen([str(exe if exe.exists() else "rerun"), "--port", str(port), "--save", str(rrd)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        time.sleep(2.0)  # the proxy is listening
        mon, blocks = alerts_of(live_model, sample_logs)
        rs = RerunStream(f"rerun+http://127.0.0.1:{port}/proxy")
        for arms, al in blocks:
            if arms:
                rs.kinematics(arms, mon.subtask, 1000.0)
            rs.alerts(al)
        rs.close()
        time.sleep(1.5)
    finally:
        os.killpg(srv.pid, signal.SIGTERM)  # the entry point and the binary it started
        srv.wait(timeout=30)
        for _ in range(100):  # the binary has written the .rrd once it is gone
            try:
                os.killpg(srv.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
    assert rrd.exists() and rrd.stat().st_size > 0
    texts = []
    with warnings.catch_warnings():
        # `rerun --save` writes the stream as it arrives, without the footer a finished .rrd has:
        # rerun-sdk says so and reads it by scanning, which `stream()` does anyway
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = RrdReader(str(rrd))
    for chunk in reader.stream():
        if str(chunk.entity_path) == "/alerts":
            texts += [str(x) for row in chunk.to_record_batch().column("TextLog:text").to_pylist() for x in (row or [])]
    sent = [f"{a.kind}: {a.message}" for _, al in blocks for a in al]
    assert sorted(texts) == sorted(sent) and any(t.startswith("violation_start") for t in texts)
