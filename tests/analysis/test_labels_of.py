"""Steps that need ground truth name the log that has none instead of failing inside numpy."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from ctxlog.analysis.features import labels_of, load_track
from ctxlog.analysis.loso import loso
from ctxlog.errors import InputError


def test_labels_of_names_the_unlabelled_log(sample_logs: Path) -> None:
    tracks = [load_track(sample_logs / f"S{s}_T1.mcap") for s in (1, 2, 3)]
    assert [len(y) for y in labels_of(tracks)] == [len(t) for t in tracks]
    tracks[1] = dataclasses.replace(tracks[1], labels=None)
    with pytest.raises(InputError, match=r"S2_T1\.mcap: no label channel"):
        labels_of(tracks)
    with pytest.raises(InputError, match=r"S2_T1\.mcap: no label channel"):
        loso(tracks, "paper", causal=False)
