"""Nested leave one subject out: the parameters a held-out subject is scored with are chosen
without its logs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ctxlog.analysis.loso import main, nested_loso, parse_grid

GRID = "normalize=none,log;emission_weight=0.4"


def test_parse_grid_expands_every_combination() -> None:
    grid = parse_grid("normalize=none,log;emission_weight=0.2,0.8")
    assert grid == [{"normalize": "none", "emission_weight": 0.2}, {"normalize": "none", "emission_weight": 0.8},
                    {"normalize": "log", "emission_weight": 0.2}, {"normalize": "log", "emission_weight": 0.8}]
    with pytest.raises(ValueError, match="expected name=value"):
        parse_grid("normalize")


def test_held_out_subject_does_not_choose_its_own_parameters(tracks) -> None:  # type: ignore[no-untyped-def]
    subset = [t for t in tracks if t.subject in {"1", "2", "3"}]
    grid = parse_grid(GRID)
    base = {"exclude": ["grasper"]}
    res = nested_loso(subset, "hmm", grid, base)
    chosen = {r["subject"]: r["params"] for r in res["logs"]}
    assert set(chosen) == {"1", "2", "3"} and all(p in grid for p in chosen.values())
    # scramble the held-out subject's labels: its score falls, its parameters stay
    rng = np.random.default_rng(0)
    scrambled = [dataclasses.replace(t, labels=rng.permutation(t.labels)) if t.subject == "1" else t
                 for t in subset]
    res2 = nested_loso(scrambled, "hmm", grid, base)
    s1 = [r for r in res2["logs"] if r["subject"] == "1"]
    assert all(r["params"] == chosen["1"] for r in s1)
    assert max(r["overlap"] for r in s1) < min(r["overlap"] for r in res["logs"] if r["subject"] == "1")



def test_cli_prints_the_parameters_of_every_log(sample_logs, capsys) -> None:  # type: ignore[no-untyped-def]
    logs = [str(sample_logs / f"S{s}_T{t}.mcap") for s in (1, 2, 3) for t in (1, 2)]
    assert main([*logs, "--methods", "hmm", "--exclude", "grasper", "--nested", "normalize=none,log"]) == 0
    out = capsys.readouterr().out
    assert all(f"S{s}_T{t}.mcap" in out for s in (1, 2, 3) for t in (1, 2)) and "params {'normalize'" in out
