"""Checks of the ground-truth labels that training and scoring rely on.

A transcription copied onto another trial's file still parses, still has the task's gestures in
their usual order, and silently teaches a segmenter that one surgeon's motions mean another's
gestures (and scores every segmenter low on that trial). Two trials of different recordings
rarely change gesture at nearly the same instants: on JIGSAWS Suturing, Needle Passing and knot
tying the closest pair of different trials shares 0.58 of its boundaries within 0.5 s, while the
Needle Passing transcriptions of D004 and C004 share 18 of 19 (docs/results.md). With few
boundaries, agreement by chance is common (the simulated sample logs have 6 each, and several
pairs agree on all of them), so only logs with enough boundaries are compared.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .features import Track, runs

TOLERANCE_S = 0.5  # two boundaries "agree" when this close, measured from each log's first sample
MIN_SHARED = 0.8  # of each log's boundaries
MIN_BOUNDARIES = 10  # fewer: agreement by chance is too likely to mean anything


@dataclass(frozen=True)
class SharedBoundaries:
    """Two logs whose label boundaries nearly coincide: one transcription is probably a copy of
    the other (which one the labels alone cannot tell; the kinematics can: the copy is the log
    a segmenter fitted without either reads worse)."""

    a: str  # path of the first log
    b: str  # path of the second log
    shared: float  # the smaller of the two fractions of boundaries with a partner within the tolerance
    boundaries: tuple[int, int]  # label changes in a and in b
    tolerance_s: float

    def message(self) -> str:
        """One line for a warning: both files, the agreement, what to do."""
        return (f"{Path(self.a).name} and {Path(self.b).name}: {self.shared:.0%} of their label boundaries "
                f"({self.boundaries[0]} and {self.boundaries[1]}) lie within {self.tolerance_s:g} s of each other; "
                "one transcription is probably a copy of the other (leave the copy out of training and scoring)")


def boundaries_s(track: Track) -> np.ndarray:
    """Times (s from the log's first sample) where the ground-truth label changes (into or out
    of unlabelled frames too); empty for an unlabelled log."""
    if track.labels is None or len(track.labels) < 2:
        return np.zeros(0)
    ch = runs(track.labels)[0][1:]  # every run's start but the first
    return (np.asarray(track.t_ns)[ch] - int(track.t_ns[0])) / 1e9


def _fraction_near(x: np.ndarray, ref: np.ndarray, tol_s: float) -> float:
    j = np.clip(np.searchsorted(ref, x), 1, len(ref) - 1)
    d = np.minimum(np.abs(x - ref[j - 1]), np.abs(x - ref[j])) if len(ref) > 1 else np.abs(x - ref[0])
    return float(np.mean(d <= tol_s))


def shared_boundaries(tracks: Sequence[Track], tolerance_s: float = TOLERANCE_S, min_shared: float = MIN_SHARED,
                      min_boundaries: int = MIN_BOUNDARIES) -> list[SharedBoundaries]:
    """Pairs of different logs (by path) whose label boundaries agree: at least ``min_shared`` of
    each log's boundaries lie within ``tolerance_s`` of one of the other's; logs with fewer than
    ``min_boundaries`` boundaries are not compared. Most shared first."""
    b = {t.path: boundaries_s(t) for t in tracks}
    out = []
    for pa, pb in itertools.combinations(sorted(b), 2):
        x, y = b[pa], b[pb]
        if len(x) < min_boundaries or len(y) < min_boundaries:
            continue
        shared = min(_fraction_near(x, y, tolerance_s), _fraction_near(y, x, tolerance_s))
        if shared >= min_shared:
            out.append(SharedBoundaries(pa, pb, shared, (len(x), len(y)), tolerance_s))
    return sorted(out, key=lambda s: -s.shared)


__all__ = ["MIN_BOUNDARIES", "MIN_SHARED", "TOLERANCE_S", "SharedBoundaries", "boundaries_s", "shared_boundaries"]
