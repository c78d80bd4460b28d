"""The numeric /ctxlog/plot/ channels annotate writes, and the Foxglove layout over them, on an
annotated sample log (F1_grasper_open, learned from the fault-free sample logs)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ctxlog.analysis import annotate_log
from ctxlog.cli.app import app
from ctxlog.log import LogReader
from tests.log.test_foxglove_js import foxglove_tool  # noqa: F401  (fixture: Foxglove's reader)
from viewers.foxglove import (
    SHIPPED_LAYOUT,
    check_paths,
    default_layout,
    layout_for_log,
    message_paths,
)


@pytest.fixture(scope="module")
def annotated(faulty_logs: list[Path], model, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    src = next(p for p in faulty_logs if p.stem == "F1_grasper_open")
    out = tmp_path_factory.mktemp("plot") / "F1_ann.mcap"
    return annotate_log(src, out, model, vision_workers=0), out


def test_violation_flags_and_excess_follow_the_events(annotated) -> None:  # type: ignore[no-untyped-def]
    s, out = annotated
    assert s.violations, "F1 (grasper forced open) must violate"
    with LogReader(out) as r:
        t0, t1 = r.start_ns, r.end_ns
        for v in s.violations:
            key = f"{v.decoding}/{v.arm}/{v.parameter}"
            t, flag = r.scalars(f"/ctxlog/plot/violation/{key}")
            assert t[0] == s.start_ns >= t0 and t[-1] == s.end_ns <= t1
            assert np.all(np.diff(t) > 0) and set(np.unique(flag)) <= {0.0, 1.0}
            assert flag[np.searchsorted(t, v.start_ns, side="right") - 1] == 1.0  # 1 from the start ...
            after = np.searchsorted(t, v.end_ns, side="right")
            others = [w for w in s.violations if (w.decoding, w.arm, w.parameter) == (v.decoding, v.arm, v.parameter)]
            if not any(w.start_ns <= v.end_ns + 1 <= w.end_ns + 1 for w in others if w is not v):
                assert flag[after] == 0.0  # ... to its end, then 0
            te, ex = r.scalars(f"/ctxlog/plot/excess/{key}")
            inside = (te >= v.start_ns) & (te <= v.end_ns)
            assert ex[inside].max() == pytest.approx(abs(v.extreme - v.limit), rel=1e-9)
            assert (ex >= 0).all() and ex[0] == 0.0 and ex[-1] == 0.0
            meta = r.channel(f"/ctxlog/plot/excess/{key}").metadata
            assert meta["unit"] == v.unit


def test_bounds_and_time_to_react(annotated) -> None:  # type: ignore[no-untyped-def]
    s, out = annotated
    with LogReader(out) as r:
        doc = json.loads(r.attachments()["ctxlog.bounds.json"])
        offline = r.labels("/ctxlog/subtask")
        for p in doc["parameters"]:
            t, lo = r.scalars(f"/ctxlog/plot/bound/{p['arm']}/{p['parameter']}/lower")
            _, hi = r.scalars(f"/ctxlog/plot/bound/{p['arm']}/{p['parameter']}/upper")
            for start, _, sid in offline.spans():
                i = int(np.searchsorted(t, start))
                want = p["bounds"].get(str(sid))
                if want is not None and t[i] == start:
                    assert (lo[i], hi[i]) == (pytest.approx(want[0]), pytest.approx(want[1]))
        for react in s.reactions:
            t, secs = r.scalars(f"/ctxlog/plot/time_to_react/{react.decoding}")
            i = np.searchsorted(t, react.violation.start_ns)
            assert t[i] == react.violation.start_ns and secs[i] == pytest.approx(react.seconds)
            assert secs[0] == 0.0 and secs[-1] == 0.0


def test_foxglove_layout_paths_exist_in_the_log(annotated, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, out = annotated
    layout = layout_for_log(out)
    paths = [p for ps in message_paths(layout).values() for p in ps]
    assert "/kinematics/left.position.x" in paths and "/ctxlog/plot/bound/left/grasper/upper.value" in paths
    assert any(p.startswith("/ctxlog/plot/violation/offline/left/grasper") for p in paths)
    assert any(p.startswith("/ctxlog/plot/time_to_react/") for p in paths)
    assert "/camera/endoscope" in paths and "/ctxlog/subtask.name" in paths
    assert check_paths(layout, out) == []  # every topic exists, every field is in its schema
    # a path to a missing field or channel is caught
    layout["configById"]["Plot!left_x"]["paths"].append({"value": "/kinematics/left.position.w"})
    layout["configById"]["Plot!left_x"]["paths"].append({"value": "/no/such.value"})
    bad = check_paths(layout, out)
    assert len(bad) == 2 and "no field 'w'" in bad[0] and "no channel /no/such" in bad[1]
    # the shipped layout is the default one, and the CLI writes the per-log one
    assert json.loads(SHIPPED_LAYOUT.read_text()) == default_layout()
    dst = tmp_path / "layout.json"
    res = CliRunner().invoke(app, ["review", str(out), "-o", str(tmp_path / "r.rrd"), "--no-video",
                                   "--foxglove-layout", str(dst)])
    assert res.exit_code == 0, res.output
    assert json.loads(dst.read_text()) == layout_for_log(out)


def test_foxglove_reader_resolves_every_layout_path(foxglove_tool: Path, annotated) -> None:  # type: ignore[no-untyped-def]  # noqa: F811
    """Foxglove's own reader (@mcap/core + protobufjs) decodes each channel the layout opens, and
    each message path's fields exist in the decoded message."""
    _, out = annotated
    res = subprocess.run(["node", str(foxglove_tool / "check.mjs"), str(out)], check=True,
                         capture_output=True, text=True, timeout=120)
    fox = json.loads(res.stdout)
    for pid, paths in message_paths(layout_for_log(out)).items():
        for path in paths:
            topic, _, fields = path.partition(".")
            assert fox[topic]["count"] > 0, (pid, path)
            node = fox[topic]["first"]
            for name in filter(None, fields.split(".")):
                assert name in node, (pid, path, sorted(node))
                node = node[name]
            if fields.endswith("value"):
                assert isinstance(node, (int, float)), (pid, path, node)
