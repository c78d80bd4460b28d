"""Campaign grid expansion, parallel execution, resumability (no detector needed: margins=[])."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ctxlog.errors import InputError
from ctxlog.evaluate.campaign import CampaignConfig, CampaignError, load_results, run_campaign
from ctxlog.evaluate.report import has_steps
from ctxlog.evaluate.results import RunResult
from ctxlog.log import LogReader, Topic

GRID = """
[campaign]
logs = ["logs/S*_T1.mcap"]
margins = []
seeds = [0, 1]
model = "model.json"

[[scenario]]
name = "sudden jump"
kind = "jump"
magnitude = [0.01, 0.02]
subtask = ["Grabbing the block"]
duration_s = 0.2

[[scenario]]
name = "block drop"
kind = "grasper"
magnitude = 0.8
subtask = [3]
"""


@pytest.fixture
def grid(tmp_path: Path, small_logs: list[Path]) -> Path:
    (tmp_path / "model.json").write_text("{}")
    p = tmp_path / "grid.toml"
    p.write_text(GRID)
    return p


def test_grid_expansion_is_deterministic(grid: Path):
    cfg = CampaignConfig.from_toml(grid)
    assert [p.name for p in cfg.logs] == ["S1_T1.mcap", "S2_T1.mcap"]
    a = [f.digest() for f in cfg.scenarios[0].faults(0)]
    assert a == [f.digest() for f in cfg.scenarios[0].faults(0)]
    assert a != [f.digest() for f in cfg.scenarios[0].faults(1)]  # the seed moves the window
    assert len(cfg.scenarios[0].faults(0)) == 2 and len(cfg.scenarios[1].faults(0)) == 1


def test_campaign_runs_in_parallel_and_resumes(grid: Path, tmp_path: Path):
    cfg = CampaignConfig.from_toml(grid)
    out = tmp_path / "camp"
    seen: list[str] = []
    s1 = run_campaign(cfg, out, workers=2, on_run=lambda r: seen.append(r.run_id))
    # per log: 1 control + (2 jumps + 1 drop) x 2 seeds = 7; two logs
    assert (s1.total, s1.done, s1.skipped, s1.failed) == (14, 14, 0, [])
    assert len(set(seen)) == 14
    res = load_results(out)
    assert len(res) == 14
    jump = next(r for r in res if r.scenario == "sudden jump")
    with LogReader(jump.faulty_log) as r:
        (ev,) = r.events(Topic.TRUTH_FAULT)
        assert ev.metadata["type"] == "jump"
    assert jump.window is not None and jump.window.subtask == 2 and jump.truth.available is False
    # the result file reads back as the same record, and a format-1 file (before the causal
    # violations' steps) still loads; a newer format or a non-result is refused by name
    doc = json.loads((out / "runs" / f"{jump.run_id}.json").read_text())
    assert RunResult.from_json(doc).to_json() == doc
    old = {**doc, "format": 1, "margins": {k: {kk: vv for kk, vv in m.items() if not kk.startswith("causal_violations")}
                                           for k, m in doc["margins"].items()}}
    r1 = RunResult.from_json(old)
    assert r1.format == 1 and r1.truth == jump.truth and r1.window == jump.window and not has_steps([r1])
    with pytest.raises(InputError, match="newer than this ctxlog"):
        RunResult.from_json({**doc, "format": 99}, where="x.json")
    with pytest.raises(InputError, match=r"x\.json: not a campaign run result"):
        RunResult.from_json({"margins": {}}, where="x.json")
    ctrl = next(r for r in res if r.scenario == "none")
    assert ctrl.fault is None and ctrl.faulty_log == ctrl.log
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    # a second identical call does no work
    s2 = run_campaign(cfg, out, workers=2)
    assert (s2.done, s2.skipped) == (0, 14)
    assert mtimes == {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    # an interrupted run (result missing, stale .part left behind) is redone, only it
    victim = out / "runs" / f"{jump.run_id}.json"
    victim.rename(victim.with_name(victim.name + ".part"))
    s3 = run_campaign(cfg, out, workers=1)
    assert (s3.done, s3.skipped) == (1, 13)
    assert json.loads(victim.read_text())["run_id"] == jump.run_id


def test_campaign_records_errors_and_rejects_bad_grids(tmp_path: Path, small_logs: list[Path]):
    (tmp_path / "model.json").write_text("{}")
    doc = {"campaign": {"logs": [str(small_logs[0])], "margins": [], "model": str(tmp_path / "model.json"),
                        "controls": False},
           "scenario": [{"name": "bad", "kind": "jump", "magnitude": [0.01], "subtask": ["Dropping"]}]}
    cfg = CampaignConfig.from_dict(doc)
    s = run_campaign(cfg, tmp_path / "c", workers=1)
    assert s.done == 1 and len(s.failed) == 1
    (r,) = load_results(tmp_path / "c")
    assert r.error is not None and "Dropping" in r.error
    assert run_campaign(cfg, tmp_path / "c", workers=1).done == 0  # deterministic error: not redone
    assert run_campaign(cfg, tmp_path / "c", workers=1, retry_failed=True).done == 1
    with pytest.raises(CampaignError, match="matches no file"):
        CampaignConfig.from_dict({"campaign": {"logs": ["nope/*.mcap"]}, "scenario": [{}]})
    with pytest.raises(CampaignError, match="scenario"):
        CampaignConfig.from_dict({"campaign": {"logs": [str(small_logs[0])]},
                                  "scenario": [{"name": "x", "kind": "jump", "magnitude": 1, "bogus": 1}]})


@pytest.mark.parametrize("name,runs", [("campaign_study.toml", 70), ("campaign_large.toml", 190),
                                       ("campaign_demo.toml", 25)])
def test_shipped_grids_expand(name: str, runs: int, sample_logs: Path, tmp_path: Path):
    """The grids in docs/ (evaluate's default, the larger check, make demo's) parse and expand to
    the documented number of runs over the sample logs (models are not learned: margins = [])."""
    from ctxlog.evaluate.campaign import expand_runs

    doc = Path(__file__).resolve().parents[2] / "docs" / name
    if not any(sample_logs.glob("S*_T*.mcap")):
        pytest.skip(f"no sample logs in {sample_logs}")
    cfg = CampaignConfig.from_toml(doc, overrides={"margins": []})
    assert len(expand_runs(cfg, tmp_path)) == runs


SUBSAMPLE_GRID = """
[campaign]
logs = [{logs}]
margins = []
seeds = [0, 1, 2]
model = "model.json"
controls = false
per_scenario = 4

[[scenario]]
name = "sudden jump"
kind = "jump"
magnitude = [0.01, 0.02]
subtask = ["Moving to the block", "Grabbing the block"]
duration_s = 0.2
"""


def _demo(path: Path, trial: str, where: str, units: dict[str, str] | None = None) -> Path:
    """A small simulated-looking log (provenance subject 1, ``trial``, seed 1001) whose only
    difference from its twin is the ``/truth/events`` string (mm in older logs, m now)."""
    from .conftest import write_log

    return write_log(path, "1", provenance={"source_format": "sim", "subject": "1", "trial": trial, "seed": "1001"},
                     truth_events=([(100, {"type": "block_picked", "where": where})], units or {"source": "test"}))


def _kept(tmp_path: Path, logs: list[Path]) -> list[tuple[str, str]]:
    """(log file name, fault digest) of the runs the per-scenario subsample keeps."""
    from ctxlog.evaluate.campaign import expand_runs
    from ctxlog.faults import FaultSpec

    grid = tmp_path / f"grid-{len(list(tmp_path.glob('grid-*')))}.toml"
    (tmp_path / "model.json").write_text("{}")
    grid.write_text(SUBSAMPLE_GRID.format(logs=", ".join(json.dumps(str(p)) for p in logs)))
    cfg = CampaignConfig.from_toml(grid)
    runs = expand_runs(cfg, tmp_path / "out")
    return [(Path(r.log).name, FaultSpec.from_dict(r.fault).digest()) for r in runs]


def test_subsample_follows_the_provenance_not_the_bytes(tmp_path: Path):
    """A log regenerated with other event strings (same subject, trial, seed) keeps its runs;
    another trial of the subject gets another subsample; without the provenance the file hash
    decides."""
    from ctxlog.evaluate.campaign import sha256_file, subsample_identity
    from ctxlog.sim.world import EVENT_UNITS

    for d in ("old", "new", "t2"):
        (tmp_path / d).mkdir()
    old = _demo(tmp_path / "old" / "S1_T1.mcap", "1", "-125.11,-52.09,-25.00")
    new = _demo(tmp_path / "new" / "S1_T1.mcap", "1", "-0.12511,-0.05209,-0.02500",
                {"source": "test", "units": EVENT_UNITS})
    other = _demo(tmp_path / "t2" / "S1_T2.mcap", "2", "-125.11,-52.09,-25.00")
    assert sha256_file(old) != sha256_file(new)
    assert subsample_identity(old, sha256_file(old)) == {"subject": "1", "trial": "1", "seed": "1001"}
    kept_old, kept_new = _kept(tmp_path, [old]), _kept(tmp_path, [new])
    assert len(kept_old) == 4  # of 2 magnitudes x 2 subtasks x 3 seeds = 12
    assert kept_old == kept_new
    kept_other = _kept(tmp_path, [other])
    assert len(kept_other) == 4 and {f for _, f in kept_other} != {f for _, f in kept_old}
    # both logs in one campaign: the same 4 of 24 whichever version of trial 1 is in it
    assert _kept(tmp_path, [old, other]) == _kept(tmp_path, [new, other])


def test_subsample_without_provenance_uses_the_file_hash(tmp_path: Path, small_logs: list[Path]):
    """The small logs' provenance has a subject but no trial or seed: their sha256 keys them."""
    from ctxlog.evaluate.campaign import sha256_file, subsample_identity

    a = small_logs[0]
    assert subsample_identity(a, sha256_file(a)) == {"sha256": sha256_file(a)}
    b = tmp_path / "copy" / a.name
    b.parent.mkdir()
    b.write_bytes(a.read_bytes())
    assert _kept(tmp_path, [a]) == _kept(tmp_path, [b])  # same bytes, same runs
