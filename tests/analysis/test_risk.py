"""The failure-risk model on hand-built violations with known answers, and its parameters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis.constraints import grasper_rate, parameter_values, tool_speed, tool_velocity
from ctxlog.analysis.features import Track
from ctxlog.analysis.risk import FailureRisk, excess_features, record_setting
from ctxlog.analysis.violations import Violation, excess_steps
from ctxlog.errors import ModelError
from ctxlog.log import Kinematics

MS = 1_000_000


def viol(param: str, bound: str, start_ms: int, excess: list[float], limit: float = 0.12,
         unit: str = "rad", subtask: str = "Moving up", decoding: str = "causal") -> Violation:
    """A violation whose excess grows through ``excess``, one value per ms from ``start_ms``."""
    steps = excess_steps(np.arange(len(excess), dtype=np.int64) * MS + start_ms * MS, np.asarray(excess),
                         1e-3 if unit == "rad" else 1e-4)
    ext = limit + max(excess) if bound == "upper" else limit - max(excess)
    return Violation(param, "left", 3, subtask, bound, limit, ext, unit, 0.0, decoding, start_ms * MS,
                     (start_ms + len(excess) - 1) * MS, steps)


def ramp(to: float, n: int = 100) -> list[float]:
    return list(np.linspace(0.0, to, n))


# Loosened grips that hold the block (excess up to 0.2 / 0.33 rad) and grips that open until it
# slips at 0.38 rad of excess (the run fails at the sample where the ramp reaches it).
HARMLESS = [[viol("grasper", "upper", 1000, ramp(x))] for x in (0.2, 0.25, 0.33, 0.3)]
DROPS = [[viol("grasper", "upper", 2000, ramp(x))] for x in (0.8, 1.0, 1.2)]


def drop_time(x: float, start_ms: int = 2000) -> int:
    e = np.linspace(0.0, x, 100)
    return (start_ms + int(np.argmax(e >= 0.38))) * MS


def test_excess_steps_are_the_running_maximum():
    t = np.arange(6, dtype=np.int64) * MS
    s = excess_steps(t, np.array([0.0, 0.0015, 0.001, 0.0031, 0.0032, 0.0049]), 1e-3)
    # a step each time the running maximum enters a new multiple of 1 mrad (0.001 and 0.0032 do not)
    assert s == [(0, 0.0), (1 * MS, 0.0015), (3 * MS, 0.0031), (5 * MS, 0.0049)]


def test_features_see_only_the_past():
    run = DROPS[0]
    f_all = excess_features(run, ["left grasper upper"])
    f_before = excess_features(run, ["left grasper upper"], until_ns=drop_time(0.8))
    assert f_all[0] == pytest.approx(0.8)
    assert 0.36 < f_before[0] < 0.38  # what the monitor knew just before the block slipped
    assert excess_features(run, ["left z lower"])[0] == 0.0
    assert excess_features(run, ["left grasper upper"], decoding="offline")[0] == 0.0


def test_learns_a_threshold_between_harmless_and_failing_grips():
    runs = HARMLESS + DROPS
    fails = [None] * len(HARMLESS) + [drop_time(x) for x in (0.8, 1.0, 1.2)]
    fr = FailureRisk().fit(runs, fails, ["" for _ in HARMLESS] + ["block_dropped_unintended"] * 3)
    assert len(fr.rules()) == 1 and fr.failure_.tolist() == ["block_dropped_unintended"]
    ftype, [(key, thr)] = fr.rules()[0]
    assert ftype == "block_dropped_unintended" and key == "left grasper upper"
    assert 0.33 < thr < 0.37
    assert not fr.predict(HARMLESS).any() and fr.predict(DROPS).all()
    for run, x in zip(DROPS, (0.8, 1.0, 1.2), strict=True):
        a = fr.alarm(run)
        assert a is not None and a.t_ns < drop_time(x) and a.failure == "block_dropped_unintended"
        assert a.violations == run and "left grasper upper excess >=" in a.rule


def test_one_rule_per_failure_type():
    dives = [[viol("z", "lower", 500, ramp(0.004), limit=0.02, unit="m", subtask="Grabbing the block")]
             for _ in range(3)]
    skims = [[viol("z", "lower", 500, ramp(0.0005), limit=0.02, unit="m", subtask="Grabbing the block")]
             for _ in range(3)]
    runs = HARMLESS + DROPS + dives + skims
    fails = [None] * 4 + [drop_time(x) for x in (0.8, 1.0, 1.2)] + [510 * MS + 60 * MS] * 3 + [None] * 3
    types = [""] * 4 + ["block_dropped_unintended"] * 3 + ["collision_table"] * 3 + [""] * 3
    fr = FailureRisk().fit(runs, fails, types)
    by_type = {ft: rule for ft, rule in fr.rules()}
    assert set(by_type) == {"block_dropped_unintended", "collision_table"}
    assert by_type["collision_table"][0][0] == "left z lower"
    assert fr.alarm(dives[0]).failure == "collision_table"
    assert fr.alarm(skims[0]) is None and fr.alarm(HARMLESS[0]) is None


def test_what_happens_after_the_failure_is_not_learned():
    # the violation starts after the failure: the rule cannot come from it
    late = [[viol("grasper", "upper", 3000, ramp(1.0))] for _ in range(3)]
    fr = FailureRisk().fit(HARMLESS + late, [None] * 4 + [2500 * MS] * 3)
    assert fr.rules() == [] and len(fr.excess_ge_) == 0 and not fr.predict(late).any()


def test_round_trip_and_errors(tmp_path: Path):
    fr = FailureRisk().fit(HARMLESS + DROPS, [None] * 4 + [drop_time(x) for x in (0.8, 1.0, 1.2)])
    p = fr.save(tmp_path / "risk.json")
    doc = json.loads(p.read_text())
    assert doc["kind"] == "ctxlog.FailureRisk" and doc["rules_text"][0].startswith("failure: left grasper upper")
    back = FailureRisk.load(p)
    assert back.rules() == fr.rules() and back.keys_.tolist() == fr.keys_.tolist()
    assert [back.alarm(r).t_ns for r in DROPS] == [fr.alarm(r).t_ns for r in DROPS]
    assert not list(tmp_path.glob("*.part"))
    with pytest.raises(ModelError, match="not fitted"):
        FailureRisk().alarm(DROPS[0])
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "ctxlog.Model"}')
    with pytest.raises(ModelError, match=r"bad\.json: not a ctxlog failure-risk model"):
        FailureRisk.load(bad)
    bad.write_text("{")
    with pytest.raises(ModelError, match=r"bad\.json: line 1: not valid JSON .*expected a risk model file"):
        FailureRisk.load(bad)
    doc["rules"][0]["all"][0]["key"] = "left q upper"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match="unknown keys"):
        FailureRisk.load(bad)


def test_tool_velocity_is_causal_and_in_metres_per_second():
    n = 200
    t = np.arange(n, dtype=np.int64) * MS  # 1 kHz
    pos = np.zeros((n, 3))
    pos[:, 0] = 0.05 * np.arange(n) / 1000.0  # 5 cm/s along x
    pos[150:, 2] -= 0.01  # a 1 cm drop at sample 150
    k = Kinematics(t_ns=t, position=pos)
    v = tool_velocity(k)
    assert v is not None and v.shape == (n, 3)
    assert np.allclose(v[20:150, 0], 0.05) and np.allclose(v[20:150, 2], 0.0)
    assert v[150, 2] == pytest.approx(-0.01 / 0.01)  # the whole drop inside the 10 ms window
    pos2 = pos.copy()
    pos2[160:] += 1.0  # the future does not change the past
    assert np.array_equal(tool_velocity(Kinematics(t_ns=t, position=pos2))[:160], v[:160])
    assert np.allclose(tool_speed(k)[20:150], 0.05)
    tr = Track(path="x", t_ns=t, arms={"left": k})
    assert np.array_equal(parameter_values(tr, "left", "vz"), v[:, 2])
    # one velocity serves vx, vy, vz and speed within a pass (the caller's cache)
    import ctxlog.analysis.constraints as C

    calls = []
    real = C.tool_velocity
    C.tool_velocity = lambda kin, *a: calls.append(1) or real(kin, *a)  # type: ignore[assignment]
    try:
        cache: dict = {}  # type: ignore[type-arg]
        got = {p: parameter_values(tr, "left", p, cache) for p in ("vx", "vy", "vz", "speed")}
    finally:
        C.tool_velocity = real  # type: ignore[assignment]
    assert len(calls) == 1
    assert all(np.array_equal(got[p], v[:, i]) for i, p in enumerate(("vx", "vy", "vz")))
    assert np.array_equal(got["speed"], tool_speed(k))
    g = np.full(n, 0.114)
    g[100:] += 0.9 * np.minimum(np.arange(n - 100), 300) / 300.0  # opens at 3 rad/s from sample 100
    rate = grasper_rate(Kinematics(t_ns=t, position=pos, grasper_angle=g))
    assert np.allclose(rate[20:100], 0.0) and np.allclose(rate[110:], 3.0)


def test_learn_cli_monitors_chosen_parameters(fault_free_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from typer.testing import CliRunner

    from ctxlog.analysis.model import load_model
    from ctxlog.cli.app import app

    runner = CliRunner()
    mp = tmp_path / "m.json"
    res = runner.invoke(app, ["learn", *map(str, fault_free_logs[:3]), "-o", str(mp), "--margins", "0,1",
                              "--no-vision", "--parameters", "z,vz"])
    assert res.exit_code == 0, res.output
    cons = load_model(mp).constraints
    assert sorted(set(zip(cons.parameters_, cons.units_, strict=True))) == [("vz", "m/s"), ("z", "m")]
    vz = cons.stats_[:, cons.keys.index("left.vz")]
    # the demonstrations move at a few cm/s: the learned vertical-speed envelopes say so
    assert np.all((vz[:, 0] > -0.5) & (vz[:, 0] < 0) & (vz[:, 1] > 0) & (vz[:, 1] < 0.5))
    res = runner.invoke(app, ["learn", *map(str, fault_free_logs[:3]), "-o", str(tmp_path / "n.json"),
                              "--parameters", "z,warp"])
    assert res.exit_code != 0 and "--parameters: unknown ['warp']" in res.output


def test_a_risk_model_is_bound_to_its_context_model_and_margin(tmp_path: Path):
    fr = FailureRisk().fit(HARMLESS + DROPS, [None] * 4 + [drop_time(x) for x in (0.8, 1.0, 1.2)],
                           context={"margin": "0", "model_sha256": ["ab" * 32]})
    back = FailureRisk.load(fr.save(tmp_path / "r.json"))
    back.check_context("ab" * 32, "0")
    with pytest.raises(ModelError, match="not cdcdcdcdcdcd"):
        back.check_context("cd" * 32, "0")
    with pytest.raises(ModelError, match="fitted at margin '0', not '1': annotate with --margin 0"):
        back.check_context("ab" * 32, "1")


@pytest.mark.slow
def test_annotate_with_a_risk_model_tells_a_drop_from_a_loosened_grip(model, fault_free_logs, faulty_logs,
                                                                      tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Real chain on the sample logs: a grasper opened far enough to drop the block (F1) and one
    loosened to 0.3 rad that holds it (injected and replayed here) both violate the envelopes; a
    risk model fitted on their outcomes alarms on the first, before the block falls, not the second."""
    from ctxlog.analysis.annotate import annotate_log
    from ctxlog.faults import FaultSpec, Window, inject
    from ctxlog.log import LogReader
    from viewers.review import export_review

    from .conftest import truth_failures

    f1 = next(p for p in faulty_logs if p.stem.startswith("F1"))
    loose = tmp_path / "loose.mcap"
    inject(fault_free_logs[2], loose, FaultSpec("grasper", 0.3, Window(subtask="Moving up", offset_frac=0.2,
                                                                        duration_s=1.0), mode="ramp", ramp_s=0.3))
    assert truth_failures(loose) == []  # the grip holds
    drop_ns = min(t for typ, t in truth_failures(f1) if typ == "block_dropped_unintended")
    runs, fails = [], []
    for p, fail in ((f1, drop_ns), (loose, None), (fault_free_logs[0], None)):
        s = annotate_log(p, tmp_path / f"{p.stem}.plain.mcap", model, margin=0.0, vision=False)
        runs.append(s.violations)
        fails.append(fail)
    assert any(v.decoding == "causal" for v in runs[1])  # the plain monitor flags the harmless loosening
    fr = FailureRisk(min_samples_leaf=1).fit(runs, fails, ["block_dropped_unintended", "", ""],
                           context={"margin": "0", "model_sha256": [model.sha256]})
    risk_file = fr.save(tmp_path / "risk.json")
    out = tmp_path / "f1.risk.mcap"
    s = annotate_log(f1, out, model, margin=0.0, vision=False, risk=risk_file)
    assert s.extra["risk_alarm"]["failure"] == "block_dropped_unintended"
    with LogReader(out) as r:
        alarms = r.events("/ctxlog/risk_alarms")
        logs = list(r.logs("/ctxlog/risk_log"))
        meta = json.loads(r.metadata()["ctxlog.annotation"]["risk"])
        t_risk, v_risk = r.scalars("/ctxlog/plot/risk")  # the predicted risk as a plottable 0/1
    assert len(alarms) == 1 and alarms[0].start_ns < drop_ns  # predicted before the block falls
    assert set(np.unique(v_risk)) == {0.0, 1.0} and (v_risk[t_risk < alarms[0].start_ns] == 0).all()
    assert v_risk[np.searchsorted(t_risk, alarms[0].start_ns, side="right") - 1] == 1.0 and v_risk[-1] == 1.0
    assert alarms[0].metadata["rule"].startswith("left grasper upper excess >=")
    assert len(logs) == 1 and "predicted failure: block_dropped_unintended" in logs[0].message
    assert meta["alarm"]["t_ns"] == alarms[0].start_ns and meta["rules"] == fr.to_dict()["rules_text"]
    s2 = annotate_log(loose, tmp_path / "loose.risk.mcap", model, margin=0.0, vision=False, risk=risk_file)
    assert s2.extra["risk_alarm"] is None
    with LogReader(tmp_path / "loose.risk.mcap") as r:
        assert r.has("/ctxlog/risk_alarms") and r.events("/ctxlog/risk_alarms") == []
        assert (r.scalars("/ctxlog/plot/risk")[1] == 0).all()  # the channel is there, and stays 0
    rv = export_review(out, tmp_path / "f1.rrd")
    assert rv.risk_alarms == 1 and rv.first_risk_alarm_s is not None
    with pytest.raises(ModelError, match="fitted at margin '0', not '1'"):
        annotate_log(f1, tmp_path / "x.mcap", model, margin=1.0, vision=False, risk=risk_file)
    assert not (tmp_path / "x.mcap").exists()
    # the batch audit with the same risk model: the drop is a predicted failure, the loosening not
    import shutil

    from ctxlog.audit import AuditOptions, Index, run_audit

    arch = tmp_path / "archive"
    arch.mkdir()
    shutil.copy(f1, arch / "F1.mcap")
    shutil.copy(loose, arch / "loose.mcap")
    model_file = tmp_path / "model.json"
    model.save(model_file)
    opts = AuditOptions(margin=0.0, vision=False).with_risk(risk_file)
    run_audit(arch, model_file, tmp_path / "audit", options=opts, workers=1)
    with Index(tmp_path / "audit" / "audit.sqlite", readonly=True) as ix:
        rows = {Path(r["log"]).name: r for r in ix.rows("SELECT * FROM v_logs")}
    found = {n: json.loads(Path(r["findings_json"]).read_text()) for n, r in rows.items()}
    assert [p["failure"] for p in found["F1.mcap"]["predicted"]] == ["block_dropped_unintended"]
    assert found["loose.mcap"]["predicted"] == []
    assert rows["F1.mcap"]["risk"] > rows["loose.mcap"]["risk"]
    html = (tmp_path / "audit" / "report.html").read_text()
    assert "predicted failure at (s)" in html and html.count("<td>block_dropped_unintended</td>") == 1
    with pytest.raises(ModelError):
        AuditOptions().with_risk(tmp_path / "nope.json")


def test_record_setting_violations_carry_every_feature_and_alarm() -> None:
    """Keeping only the violations that raise a key's running maximum excess changes neither
    the features at any time nor the alarm."""
    rng = np.random.default_rng(5)
    viols = []
    for i in range(300):  # a log that keeps leaving its envelope, mostly by less than before
        t0 = int(1e9) + i * 7 * MS
        key = ["grasper", "z"][i % 2]
        steps = [(t0 + j * MS, float(x)) for j, x in enumerate(np.sort(rng.random(3) * (0.5 + i / 300)))]
        viols.append(Violation(key, "left", 3 if i < 150 else 4, "Grabbing" if i < 150 else "Moving up", "upper",
                               0.1, 0.1 + steps[-1][1], "rad", 0.0, "causal", t0, t0 + 3 * MS, steps))
    kept = record_setting(viols)
    assert 2 <= len(kept) < 100
    keys = sorted({v.key for v in viols})
    for until in [None, *range(int(1e9), int(1e9) + 300 * 7 * MS, 97 * MS)]:
        assert np.array_equal(excess_features(kept, keys, until_ns=until), excess_features(viols, keys, until_ns=until))
        sub = sorted({f"{v.key} in {v.subtask_name}" for v in viols})
        assert np.array_equal(excess_features(kept, sub, until_ns=until, per_subtask=True),
                              excess_features(viols, sub, until_ns=until, per_subtask=True))
    fr = FailureRisk()
    fr.keys_, fr.units_, fr.context_, fr.n_runs_, fr.n_failures_ = np.array(keys, dtype=object), {}, {}, 0, 0
    fr.set_rules([("block_dropped_unintended", [(keys[0], 0.9)]), ("collision", [(keys[1], 0.7), (keys[0], 0.2)])])
    a, b = fr.alarm(viols), fr.alarm(kept)
    assert a is not None and b is not None and (a.t_ns, a.failure) == (b.t_ns, b.failure)


def _readable_alarm(fr: FailureRisk, violations: list[Violation]) -> tuple[int, str, str] | None:
    """The first (time, failure, rule text) at which a readable rule of ``fr`` holds, found the
    slow way: the features (:func:`excess_features`) after every step time, each rule checked
    condition by condition in plain Python, rules in their listed order."""
    keys = fr.keys_.tolist()
    times = sorted({t for v in violations if v.decoding == fr.decoding for t, _ in (v.steps or [(v.start_ns, 0.0)])})
    for t in times:
        f = excess_features(violations, keys, until_ns=t + 1, decoding=fr.decoding, per_subtask=fr.per_subtask)
        for ftype, rule in fr.rules():
            if all(f[keys.index(k)] >= thr for k, thr in rule):
                return t, ftype, fr.describe(rule)
    return None


def test_vectorized_rules_equal_the_readable_rules_on_the_sample_logs(fault_free_logs, faulty_logs,
                                                                      tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A risk model fitted on the real violations of every sample log (margin 0, their simulator
    truth) raises, on each log, the alarm its readable rules give when checked one by one; so do
    conjunctions of two keys and a rule that ties another, set from the readable form. The
    violations come from a model with the Gaussian emissions, whose context at 0 sd gives rules
    for two failure types and excesses on several keys (the boosted default gives one)."""
    from ctxlog.analysis import learn
    from ctxlog.analysis.annotate import annotate_log

    model = learn(fault_free_logs, vision=False, segmenter_params={"emission": "gaussian"})

    from .conftest import truth_failures

    runs, fails, types = [], [], []
    for p in [*faulty_logs, *fault_free_logs]:
        runs.append(annotate_log(p, tmp_path / f"{p.stem}.mcap", model, margin=0.0, vision=False).violations)
        first = min(truth_failures(p), key=lambda f: f[1], default=None)
        fails.append(None if first is None else first[1])
        types.append("" if first is None else first[0])
    fr = FailureRisk(min_samples_leaf=1).fit(runs, fails, types)
    assert len(fr.failure_) >= 2 and len(set(fr.failure_.tolist())) >= 2  # a rule per failure type seen
    assert fr.rule_index_.dtype == np.int64 and fr.key_index_.dtype == np.int64 and fr.excess_ge_.dtype == float
    assert [(str(fr.keys_[k]), t) for k, t in zip(fr.key_index_, fr.excess_ge_, strict=True)] == \
        [c for _, rule in fr.rules() for c in rule]
    learned = fr.rules()
    got = [fr.alarm(r) for r in runs]
    assert [None if a is None else (a.t_ns, a.failure, a.rule) for a in got] == [_readable_alarm(fr, r) for r in runs]
    assert sum(a is not None for a in got) >= 2 and any(a is None for a in got)
    # conjunctions of the real keys, thresholds at excesses the logs reach, and a copy of the
    # first conjunction under another failure type (the tie goes to the rule listed first)
    keys = fr.keys_.tolist()
    X = np.stack([excess_features(r, keys) for r in runs])
    top = np.sort(X, axis=0)[-2]  # each key's second-largest excess over the logs
    seen = np.flatnonzero(top > 0)
    assert len(seen) >= 2
    conj = [(f"both {keys[a]} / {keys[b]}", [(keys[a], float(top[a])), (keys[b], float(top[b]) / 2)])
            for a in seen for b in seen if a != b]
    fr.set_rules([*conj, ("tie", conj[0][1]), *learned])
    assert fr.rules()[-len(learned):] == learned
    assert len(fr.failure_) == len(conj) + 1 + len(learned) and (np.bincount(fr.rule_index_)[:len(conj)] == 2).all()
    both = [fr.alarm(r) for r in runs]
    assert [None if a is None else (a.t_ns, a.failure, a.rule) for a in both] == [_readable_alarm(fr, r) for r in runs]
    assert any(a is not None and a.failure.startswith("both ") for a in both)
    assert not any(a is not None and a.failure == "tie" for a in both)
    # per step, rule_holds over all rules at once equals each readable rule checked alone
    H = fr.rule_holds(X)
    assert H.shape == (len(runs), len(fr.failure_)) and H.any() and not H.all()
    assert H.tolist() == [[all(x[keys.index(k)] >= t for k, t in rule) for _, rule in fr.rules()] for x in X]
