"""Detection confusion tables on hand-built outcomes with known counts."""

from __future__ import annotations

import math

import pytest

from ctxlog.evaluate.detection import Outcome, confusion, confusion_from_arrays, score_vision

S = 1_000_000_000


def test_study_rules():
    outs = [
        Outcome("a", "jump", failure_ns=10 * S, first_violation_ns=8 * S),   # tp, 2 s early
        Outcome("b", "jump", failure_ns=10 * S, first_violation_ns=12 * S),  # violation late: miss
        Outcome("c", "jump", failure_ns=10 * S, first_violation_ns=None),    # miss
        Outcome("d", "jump", failure_ns=None, first_violation_ns=3 * S),     # false alarm
        Outcome("e", "jump", failure_ns=None, first_violation_ns=None),      # correct no-failure
        Outcome("f", "jump", failure_ns=20 * S, first_violation_ns=19 * S),  # tp, 1 s early
    ]
    c = confusion(outs)
    assert (c.tp, c.fp, c.fn, c.tn) == (2, 1, 2, 1)
    assert c.precision == pytest.approx(2 / 3) and c.recall == pytest.approx(0.5)
    assert c.f1 == pytest.approx(2 * (2 / 3) * 0.5 / (2 / 3 + 0.5))
    assert c.false_alarms == 1 and c.n == 6
    r = c.react_stats()
    assert r == {"mean": 1.5, "median": 1.5, "min": 1.0, "max": 2.0}
    d = c.to_dict()
    assert d["tp"] == 2 and d["react"]["min"] == 1.0


def test_empty_and_degenerate():
    c = confusion([])
    assert c.n == 0 and math.isnan(c.precision) and math.isnan(c.react_stats()["mean"])
    c = confusion_from_arrays([False, False], [False, False])
    assert (c.tn, c.f1 != c.f1) == (2, True)  # no positives at all: F1 undefined (NaN)
    c = confusion_from_arrays([True, False], [False, True])
    assert c.f1 == 0.0
    with pytest.raises(ValueError):
        confusion_from_arrays([True], [True, False])


def test_vision_scored_against_truth():
    v = score_vision([5 * S, None, 7 * S, None], [6 * S, 2 * S, None, None])
    assert (v.table.tp, v.table.fp, v.table.fn, v.table.tn) == (1, 1, 1, 1)
    assert v.delay_s == [1.0]
