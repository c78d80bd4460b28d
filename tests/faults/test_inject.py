"""Faulty MCAP output: faulty channel, /truth/fault, ctxlog.fault metadata, input untouched."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from ctxlog.errors import OutputError
from ctxlog.faults import FaultInjectionError, FaultSpec, Window, inject
from ctxlog.log import LogReader, Meta, Topic


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_inject_writes_faulty_log_and_ground_truth(clean_log: Path, tmp_path: Path):
    digest = _sha(clean_log)
    out = tmp_path / "faulty.mcap"
    spec = FaultSpec("jump", 0.02, Window(subtask="Grabbing the block", duration_s=0.3),
                     direction=(1.0, 0.0, 0.0))
    res = inject(clean_log, out, spec)
    assert _sha(clean_log) == digest  # input not modified
    assert res.consequences == "kinematics-only" and res.samples_changed == 30
    with LogReader(clean_log) as r0, LogReader(out) as r:
        k0, k = r0.kinematics(Topic.KIN_LEFT), r.kinematics(Topic.KIN_LEFT)
        inside = (k.t_ns >= res.window.start_ns) & (k.t_ns < res.window.end_ns)
        assert inside.sum() == 30
        np.testing.assert_allclose(k.position[inside] - k0.position[inside], [[0.02, 0, 0]] * 30)
        np.testing.assert_array_equal(k.position[~inside], k0.position[~inside])
        np.testing.assert_array_equal(r.kinematics(Topic.KIN_RIGHT).position,
                                      r0.kinematics(Topic.KIN_RIGHT).position)
        assert r.channel(Topic.KIN_LEFT).metadata["arm"] == "left"
        assert len(list(r.frames("/camera/endoscope"))) == 20  # video copied
        assert not r.has("/ctxlog/violations")  # stale analysis dropped
        (ev,) = r.events(Topic.TRUTH_FAULT)
        assert (ev.start_ns, ev.end_ns + 1) == (res.window.start_ns, res.window.end_ns)
        assert ev.metadata["type"] == "jump" and float(ev.metadata["magnitude"]) == 0.02
        assert ev.metadata["arm"] == "left" and ev.metadata["subtask"] == "2"
        assert json.loads(ev.metadata["direction"]) == [1.0, 0.0, 0.0]
        md = r.metadata()
        assert md[Meta.FAULT]["source_sha256"] == digest
        assert md[Meta.FAULT]["consequences"] == "kinematics-only"
        assert md["ctxlog.provenance"]["subject"] == "1"  # provenance kept
        assert FaultSpec.from_dict(json.loads(md[Meta.FAULT]["spec"])).digest() == spec.digest()


def test_inject_grasper_on_right_arm(clean_log: Path, tmp_path: Path):
    out = tmp_path / "g.mcap"
    res = inject(clean_log, out, FaultSpec("grasper", 0.1, Window(start_frac=0.5), arm="right"))
    with LogReader(out) as r:
        g = r.kinematics(Topic.KIN_RIGHT).grasper_angle
        assert (g[100:] == 0.1).all() and (g[:100] == 1.57).all()
        assert (r.kinematics(Topic.KIN_LEFT).grasper_angle == 1.57).all()
        assert r.events(Topic.TRUTH_FAULT)[0].metadata["target"] == "0.1"
    assert res.samples_changed == 100


def test_inject_errors(clean_log: Path, tmp_path: Path):
    spec = FaultSpec("jump", 0.01, Window(start_s=0.1))
    with pytest.raises(OutputError):
        inject(clean_log, clean_log, spec)
    with pytest.raises(FaultInjectionError, match="replay needs a simulated log"):
        inject(clean_log, tmp_path / "x.mcap", spec, replay=True)
    with pytest.raises(FaultInjectionError, match="no /kinematics/master_left"):
        inject(clean_log, tmp_path / "x.mcap", FaultSpec("jump", 0.01, Window(start_s=0.1), arm="master_left"))
    with pytest.raises(FaultInjectionError, match="subtask"):
        inject(clean_log, tmp_path / "x.mcap", FaultSpec("jump", 0.01, Window(subtask="nope")))
    inject(clean_log, tmp_path / "x.mcap", spec)
    with pytest.raises(OutputError, match="exists"):
        inject(clean_log, tmp_path / "x.mcap", spec)
    assert not list(tmp_path.glob("*.part"))
