"""Fixtures for the simulator tests: one small demonstration, written once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from ctxlog.sim.output import write_mcap, write_truth_json
from ctxlog.sim.replay import SimResult, generate


@pytest.fixture(scope="session")
def demo() -> SimResult:
    """Subject 2, trial 1 at 320x240 (kinematics at 1 kHz, 30 fps)."""
    return generate(2, 1, 77, width=320, height=240)


@pytest.fixture(scope="session")
def demo_files(demo: SimResult, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("sim")
    raw = d / "raw"
    raw.mkdir()
    mcap = write_mcap(demo, d / "demo.mcap", jpeg_quality=80, raw_dir=raw, raw_stem="demo")
    truth = write_truth_json(demo, d / "demo.truth.json", name="demo")
    return {"mcap": mcap, "truth": truth, "csv": raw / "demo.csv", "video": raw / "demo.mp4",
            "frames": raw / "demo_frames.csv", "dir": d}
