"""The shipped sample logs: contents, intended fault outcomes, size, bit-exact regeneration, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.log import LogReader, Topic
from ctxlog.sim.samples import DEMOS, FAULTS, SAMPLES, build_sample

EXPECTED = {
    "F1_grasper_open": "block_dropped_unintended",
    "F2_grasper_closed_drop": "drop_failed",
    "F3_jump": "collision_table",
}


@pytest.fixture(scope="module")
def manifest(sample_logs: Path) -> dict:
    path = sample_logs / "manifest.json"
    if not path.exists():
        pytest.skip(f"{path} missing: run `ctxlog simulate --sample-logs {sample_logs}`")
    return json.loads(path.read_text())


def test_manifest_lists_every_file(manifest: dict, sample_logs: Path) -> None:
    assert [e["name"] for e in manifest["logs"]] == list(SAMPLES)
    assert len(DEMOS) == 10 and len({d.subject for d in DEMOS}) == 5 and len(FAULTS) == 3
    total = 0
    for e in manifest["logs"]:
        for rel, info in e["files"].items():
            p = sample_logs / rel
            assert p.stat().st_size == info["bytes"], rel
            total += info["bytes"]
    assert total == manifest["total_bytes"]
    on_disk = sum(p.stat().st_size for p in sample_logs.rglob("*") if p.is_file())
    assert on_disk < 25_000_000  # the hard limit for the shipped set
    raw = sorted(p.name for p in (sample_logs / "raw").iterdir())
    assert len([n for n in raw if n.endswith("_frames.csv")]) == 2


@pytest.mark.parametrize("name", list(SAMPLES))
def test_sample_log_contents(name: str, sample_logs: Path, manifest: dict) -> None:
    with LogReader(sample_logs / f"{name}.mcap") as r:
        prov = r.metadata()["ctxlog.provenance"]
        assert prov["source_format"] == "sim" and prov["task"] == "debridement"
        assert prov["seed"] == str(SAMPLES[name].seed)
        types = [e.metadata["type"] for e in r.events(Topic.TRUTH_EVENTS)]
        assert len(r.labels(Topic.LABEL_SUBTASK).spans()) == 7
        if name in EXPECTED:
            fault = r.events(Topic.TRUTH_FAULT)
            assert len(fault) == 1 and fault[0].metadata["type"] == SAMPLES[name].fault["type"]
            assert EXPECTED[name] in types
            ev = next(e for e in r.events(Topic.TRUTH_EVENTS) if e.metadata["type"] == EXPECTED[name])
            assert fault[0].start_ns <= ev.start_ns <= fault[0].end_ns + 100_000_000
            assert "block_in_receptacle" not in types or name == "F3_jump"
        else:
            assert not r.has(Topic.TRUTH_FAULT)
            assert types == ["block_picked", "block_released", "block_in_receptacle"]


def test_regenerates_bit_exactly(tmp_path: Path, sample_logs: Path, manifest: dict) -> None:
    """A fault log (perturbation + replay + rendering) regenerated from its seed is identical."""
    name = "F1_grasper_open"
    entry = build_sample(SAMPLES[name], tmp_path)
    shipped = next(e for e in manifest["logs"] if e["name"] == name)
    assert entry == shipped
    assert (tmp_path / f"{name}.mcap").read_bytes() == (sample_logs / f"{name}.mcap").read_bytes()


def test_cli_replay_keeps_input_and_recomputes_truth(tmp_path: Path, sample_logs: Path,
                                                      manifest: dict) -> None:
    src = sample_logs / "F2_grasper_closed_drop.mcap"
    out = tmp_path / "replayed.mcap"
    res = CliRunner().invoke(app, ["simulate", "--replay", str(src), "-o", str(out),
                                   "--width", "160", "--height", "120", "--seed", "3"])
    assert res.exit_code == 0, res.output
    with LogReader(src) as a, LogReader(out) as b:
        ka, kb = a.kinematics(Topic.KIN_LEFT), b.kinematics(Topic.KIN_LEFT)
        assert np.array_equal(ka.position, kb.position) and np.array_equal(ka.t_ns, kb.t_ns)
        assert np.array_equal(a.labels(Topic.LABEL_SUBTASK).t_ns, b.labels(Topic.LABEL_SUBTASK).t_ns)
        assert [e.metadata for e in a.events(Topic.TRUTH_FAULT)] == \
            [e.metadata for e in b.events(Topic.TRUTH_FAULT)]
        assert [e.metadata["type"] for e in b.events(Topic.TRUTH_EVENTS)] == \
            [e.metadata["type"] for e in a.events(Topic.TRUTH_EVENTS)]
        assert next(b.frames("/camera/endoscope")).image().shape == (120, 160, 3)
        assert b.metadata()["ctxlog.provenance"]["replay_of"] == src.name
    assert (tmp_path / "replayed.truth.json").exists()
    again = CliRunner().invoke(app, ["simulate", "--replay", str(src), "-o", str(out)])
    assert again.exit_code == 5 and "exists" in again.output


def test_cli_generate_with_raw(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    res = CliRunner().invoke(app, ["simulate", "--subject", "3", "--trial", "4", "--seed", "11",
                                   "-o", str(tmp_path / "x.mcap"), "--raw-dir", str(raw),
                                   "--width", "160", "--height", "120", "--jpeg-quality", "70"])
    assert res.exit_code == 0, res.output
    assert "block_picked" in res.output
    assert sorted(p.name for p in raw.iterdir()) == ["x.csv", "x.mp4", "x_frames.csv"]
    bad = CliRunner().invoke(app, ["simulate", "-o", str(tmp_path / "y.txt")])
    assert bad.exit_code == 5
