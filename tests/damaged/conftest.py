"""Fixtures of the damaged-input suite: a model learned once per session, small-chunk copies of
a faulty sample log (so that one damaged chunk leaves most of the log intact)."""

from __future__ import annotations

from pathlib import Path

import pytest

from . import mutate

F1 = "F1_grasper_open.mcap"


@pytest.fixture(scope="session")
def model_file(sample_logs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A context model (no video reference) learned from every fault-free sample log."""
    from ctxlog.analysis import learn

    logs = sorted(sample_logs.glob("S*_T*.mcap"))
    if len({p.stem.split("_T")[0] for p in logs}) < 3:
        pytest.skip(f"need fault-free sample logs of >= 3 subjects in {sample_logs}")
    path = tmp_path_factory.mktemp("model") / "model.json"
    learn(logs, vision=False).save(path)
    return path


@pytest.fixture(scope="session")
def f1_plain(sample_logs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """F1 rewritten uncompressed in 64 KiB chunks (bytes of one chunk can be edited in place)."""
    src = sample_logs / F1
    if not src.is_file():
        pytest.skip(f"{src} not found")
    return mutate.rechunked(src, tmp_path_factory.mktemp("f1") / "f1_plain.mcap", compression="none")


@pytest.fixture(scope="session")
def f1_small(sample_logs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """F1 rewritten zstd-compressed in 64 KiB chunks."""
    src = sample_logs / F1
    if not src.is_file():
        pytest.skip(f"{src} not found")
    return mutate.rechunked(src, tmp_path_factory.mktemp("f1") / "f1_small.mcap")
