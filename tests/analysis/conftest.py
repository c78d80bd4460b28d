"""Session fixtures for the analysis tests: sample logs, fitted models (cached), JIGSAWS logs.

Sample logs come from sample_logs/ (override with CTXLOG_SAMPLE_LOGS=dir); fitted models are
cached per session so the suite stays within a few minutes on 2 cores.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ctxlog.analysis import learn
from ctxlog.analysis.features import load_track
from ctxlog.log import LogReader

FAILURE_TYPES = ("block_dropped_unintended", "drop_failed", "collision_table", "collision_obstacle")


def _sample_dir(default: Path) -> Path:
    return Path(os.environ.get("CTXLOG_SAMPLE_LOGS") or default)


@pytest.fixture(scope="session")
def fault_free_logs(sample_logs: Path) -> list[Path]:
    d = _sample_dir(sample_logs)
    logs = sorted(d.glob("S*_T*.mcap"))
    subjects = {p.stem.split("_T")[0] for p in logs}
    if len(subjects) < 3:
        pytest.skip(f"need fault-free sample logs of >= 3 subjects in {d} (found {len(logs)} logs); "
                    "generate them with `ctxlog simulate` (see README)")
    return logs


@pytest.fixture(scope="session")
def faulty_logs(sample_logs: Path) -> list[Path]:
    logs = sorted(_sample_dir(sample_logs).glob("F*.mcap"))
    logs = [p for p in logs if not p.stem.endswith("_ann")]
    if not logs:
        pytest.skip("no fault-injected sample logs (F*.mcap) in sample_logs/")
    return logs


@pytest.fixture(scope="session")
def model(fault_free_logs: list[Path]):  # type: ignore[no-untyped-def]
    """The default model learned from every fault-free sample log (with video reference)."""
    return learn(fault_free_logs)


@pytest.fixture(scope="session")
def tracks(fault_free_logs: list[Path]):  # type: ignore[no-untyped-def]
    return [load_track(p) for p in fault_free_logs]


@pytest.fixture(scope="session")
def jigsaws_logs(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """The 13 knot-tying trials converted with the project's converter."""
    src = shared_data / "JIGSAWS_Knot_Tying"
    if not src.is_dir():
        pytest.skip(f"{src} not found")
    import converters

    out = tmp_path_factory.mktemp("jigsaws")
    converters.convert(src, out)
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 13
    return logs


def truth_failures(path: Path) -> list[tuple[str, int]]:
    """(type, time ns) of the physical failures in /truth/events."""
    with LogReader(path) as r:
        if not r.has("/truth/events"):
            return []
        return [(e.metadata.get("type", ""), e.start_ns) for e in r.events("/truth/events")
                if e.metadata.get("type") in FAILURE_TYPES]


def truth_fault(path: Path) -> tuple[int, int] | None:
    with LogReader(path) as r:
        if not r.has("/truth/fault"):
            return None
        ev = r.events("/truth/fault")
        return (ev[0].start_ns, ev[0].end_ns) if ev else None
