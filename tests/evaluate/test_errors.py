"""Executional errors on real JIGSAWS Suturing / Needle Passing: the error channel, learning from
error-free clips, annotate's predicted errors, the export's columns and the window scoring."""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import converters
from converters import BadInputError
from ctxlog.analysis import annotate_log, learn
from ctxlog.analysis.constraints import STATS
from ctxlog.analysis.errors import (
    ExecutionalErrorDetector,
    _Forest,
    _training_frames,
)
from ctxlog.cli.app import app
from ctxlog.evaluate.errors import ROWS, evaluate_errors, metrics, score_windows, window_samples
from ctxlog.log import LogReader, Topic

pytestmark = pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")


def _csv_clips(path):
    with open(path) as f:
        return [(int(r["start_frame"]), int(r["end_frame"]), r["gesture"], int(r["error"]), r["error_types"])
                for r in csv.DictReader(f)]


def _clip_samples(task, clips_by_trial, keep) -> dict[str, int]:
    """Per gesture id ("1" for G1): the samples of the clips ``keep(trial, erroneous)`` takes,
    counted from the JIGSAWS CSVs (clips cut at the kinematics' last row)."""
    out: dict[str, int] = {}
    for trial, cs in clips_by_trial.items():
        rows = sum(1 for ln in (task / "kinematics" / "AllGestures" / f"{trial}.txt").read_text().splitlines()
                   if ln.strip())
        for s_, e_, g, err, _ in cs:
            if keep(trial, err):
                out[g[1:]] = out.get(g[1:], 0) + min(e_, rows) - s_ + 1
    return out


def _constraint_samples(model) -> dict[str, int]:
    """Per gesture id: the samples the model's constraints were fitted on (left grasper's n)."""
    cons = model.constraints
    n = cons.stats_[:, cons.keys.index("left.grasper"), STATS.index("n")]
    return {str(s): int(c) for s, c in zip(cons.subtasks_, n, strict=True) if np.isfinite(c)}


@pytest.fixture(scope="module")
def suturing(shared_data, tmp_path_factory):
    """The 18 real Suturing trials converted with their error labels."""
    task = shared_data / "JIGSAWS_errors" / "Suturing"
    out = tmp_path_factory.mktemp("suturing")
    rep = converters.convert(task, out)
    assert len(rep.parts) == 18
    return task, out


def test_error_channel_matches_the_csv(suturing):
    task, out = suturing
    for kin in sorted((task / "kinematics" / "AllGestures").glob("*.txt")):
        clips = _csv_clips(task / "errors" / f"{kin.stem}.csv")
        n = sum(1 for line in kin.read_text().splitlines() if line.strip())
        with LogReader(out / f"{kin.stem}.mcap") as r:
            t = r.kinematics(Topic.KIN_LEFT).t_ns
            ids = r.labels(Topic.LABEL_ERROR).at(t)
            evs = r.events(Topic.LABEL_ERROR_CLIPS)
        assert len(evs) == len(clips)
        inside = np.zeros(n, bool)
        for (s, e, g, err, types), ev in zip(clips, evs, strict=True):
            e = min(e, n)
            inside[s - 1:e] = True
            assert (ids[s - 1:e] == err).all(), (kin.stem, s, e)
            assert ev.metadata["gesture"] == g and ev.metadata["error"] == str(err)
            assert ev.metadata["error_types"] == types
            assert ev.metadata["gesture_name"]  # the JIGSAWS name, e.g. "Orienting needle"
            assert ev.start_ns == t[s - 1] and ev.end_ns == t[e - 1]
        # frames outside every clip are unlabelled, not error-free
        assert (ids[~inside] == -1).all()
        assert inside.sum() < n or (ids >= 0).all()


def test_overlapping_clips_are_refused_with_file_and_line(shared_data, tmp_path):
    src = shared_data / "JIGSAWS_errors" / "Needle_Passing"
    task = tmp_path / "Needle_Passing"
    (task / "kinematics" / "AllGestures").mkdir(parents=True)
    (task / "errors").mkdir()
    shutil.copy(src / "kinematics" / "AllGestures" / "Needle_Passing_B001.txt", task / "kinematics" / "AllGestures")
    rows = (src / "errors" / "Needle_Passing_B001.csv").read_text().splitlines()
    s, e = rows[2].split(",")[:2]
    rows[2] = ",".join([s, str(int(e) + 400), *rows[2].split(",")[2:]])  # runs into the next clip
    (task / "errors" / "Needle_Passing_B001.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(BadInputError, match=r"Needle_Passing_B001\.csv: clips at frames .* overlap"):
        converters.convert(task / "kinematics" / "AllGestures" / "Needle_Passing_B001.txt", tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()
    rows[2] = rows[2].replace(",G", ",X")
    (task / "errors" / "Needle_Passing_B001.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(BadInputError, match=r"Needle_Passing_B001\.csv: line 3: .*gesture G1\.\.G15"):
        converters.convert(task / "kinematics" / "AllGestures" / "Needle_Passing_B001.txt", tmp_path / "o.mcap")


def test_window_scoring_hand_made_case():
    # 200 frames -> samples every 6th frame (34), windows of 10 samples every 6: starts 0, 6, 12, 18, 24
    ws = window_samples(200)
    assert [(int(w[0]), int(w[-1])) for w in ws] == [(0, 54), (36, 90), (72, 126), (108, 162), (144, 198)]
    truth = np.full(200, -1)
    truth[30:60] = 1  # an erroneous clip
    truth[60:144] = 0  # an error-free clip; frames 144.. unlabelled: the last window is not scored
    flags = np.zeros(200, bool)
    flags[90] = True  # a labelled error-free sample of windows 2 (36..90) and 3 (72..126)
    flags[150] = True  # unlabelled: counts in no window (window 4 holds it but not as labelled)
    flags[0] = True  # unlabelled: does not count in window 1
    y, p = score_windows(truth, flags)
    assert y.tolist() == [True, True, False, False]
    assert p.tolist() == [False, True, True, False]
    m = metrics(y, p)
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (1, 1, 1, 1)
    assert m["accuracy"] == 0.5 and m["f1"] == 0.5 and m["precision"] == 0.5 and m["mcc"] == 0.0
    flags[:] = False
    flags[36] = True  # erroneous sample of windows 1 and 2: both caught, nothing else flagged
    m = metrics(*score_windows(truth, flags))
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (2, 0, 0, 2) and m["mcc"] == 1.0
    assert math.isnan(metrics(np.zeros(3, bool), np.zeros(3, bool))["f1"])


def test_forest_arrays_equal_sklearn(suturing):
    from sklearn.ensemble import RandomForestClassifier

    from ctxlog.analysis.errors import Envelope
    from ctxlog.analysis.features import load_track

    _, out = suturing
    tracks = [load_track(p) for p in sorted(out.glob("*.mcap"))[:6]]
    env = Envelope.fit(tracks, [t.labels for t in tracks], [t.errors for t in tracks])
    x, y = _training_frames(tracks, [t.labels for t in tracks], [t.errors for t in tracks], env, causal=True)
    rf = RandomForestClassifier(n_estimators=12, min_samples_leaf=3, random_state=1).fit(x, y)
    forest = _Forest.from_sklearn(rf)
    np.testing.assert_allclose(forest.proba(x), rf.predict_proba(x)[:, 1], atol=1e-5)
    # node arrays in memory, lists only in the file: a JSON round trip keeps every node and result
    assert len(forest.trees) == 12 and all(t["left"].dtype == np.int64 and t["p"].dtype == float for t in forest.trees)
    trees = json.loads(json.dumps(forest.to_json()))
    assert [list(t) for t in trees] == [["left", "right", "feature", "threshold", "p"]] * 12
    assert trees[0]["left"] == rf.estimators_[0].tree_.children_left.tolist()
    back = _Forest.from_json(trees)
    assert back.to_json() == trees and np.array_equal(back.proba(x), forest.proba(x))


def test_learn_annotate_export_on_real_trials(suturing, tmp_path):
    task, out = suturing
    train = [out / f"Suturing_{t}.mcap" for t in ("B002", "B003", "C001", "C002", "D001", "D002")]
    model = learn(train, margins=(0.0, 1.0, 5.0), vision=False)
    counts = model.calibration.error_labels
    assert counts is not None
    csvs = [_csv_clips(task / "errors" / f"{p.stem}.csv") for p in train]
    assert counts["erroneous_clips_left_out"] == sum(c[3] for cs in csvs for c in cs)
    assert counts["error_free_clips"] == sum(1 - c[3] for cs in csvs for c in cs)
    assert isinstance(model.errors, ExecutionalErrorDetector)
    # the constraints hold exactly the samples of the error-free clips, per gesture
    expect = _clip_samples(task, {p.stem: cs for p, cs in zip(train, csvs, strict=True)},
                           lambda trial, err: not err)
    assert _constraint_samples(model) == expect
    mpath = tmp_path / "m.json"
    model.save(mpath)
    runner = CliRunner()
    ann = tmp_path / "E002.mcap"
    res = runner.invoke(app, ["annotate", str(out / "Suturing_E002.mcap"), "-m", str(mpath), "-o", str(ann),
                              "--no-vision"])
    assert res.exit_code == 0, res.output
    assert "predicted executional errors" in res.output
    with LogReader(ann) as r:
        assert r.has("/ctxlog/error_events") and r.has("/ctxlog/predicted_error_causal")
        evs = r.events("/ctxlog/error_events")
    assert all(e.metadata["reasons"] for e in evs)
    assert all(e.metadata["gesture"].split(" ", 1)[1] for e in evs)  # "G8 Orienting needle", not "G8"
    assert {e.metadata["decoding"] for e in evs} <= {"offline", "causal"}
    ora = tmp_path / "E002_oracle.mcap"
    s = annotate_log(out / "Suturing_E002.mcap", ora, model, vision=False, oracle_context=True)
    assert s.extra["context"].startswith("oracle")
    res = runner.invoke(app, ["export", str(ann), "-o", str(tmp_path / "x")])
    assert res.exit_code == 0, res.output
    smp = pq.read_table(tmp_path / "x" / "E002.samples.parquet")
    cols = set(smp.column_names)
    for c in ("t_ns", "t_s", "left_x_m", "right_grasper_rad", "subtask_offline", "subtask_causal_name",
              "violation_offline", "violation_causal", "predicted_error_causal", "error_probability_offline",
              "truth_error", "truth_gesture", "truth_gesture_name"):
        assert c in cols, c
    n = sum(1 for line in (task / "kinematics" / "AllGestures" / "Suturing_E002.txt").read_text().splitlines()
            if line.strip())
    assert smp.num_rows == n
    t = smp.column("t_ns").to_numpy()
    assert smp.schema.field("t_ns").type == "int64" and smp.column("t_s").to_numpy()[0] == 0.0
    np.testing.assert_allclose(np.diff(smp.column("t_s").to_numpy()), np.diff(t) / 1e9)
    clips = _csv_clips(task / "errors" / "Suturing_E002.csv")
    labelled = sum(min(e, n) - s + 1 for s, e, *_ in clips)
    assert smp.column("truth_error").null_count == n - labelled  # unlabelled stays empty, not 0
    assert smp.column("truth_error").to_numpy(zero_copy_only=False)[clips[0][0] - 1] == clips[0][3]
    names = set(smp.column("truth_gesture_name").drop_null().to_pylist())
    assert "G2 Positioning needle" in names and all(n.split(" ", 1)[0][0] == "G" and " " in n for n in names)
    viol = pq.read_table(tmp_path / "x" / "E002.violations.parquet")
    assert {"start_ns", "start_s", "duration_s", "limit", "extreme", "excess"} <= set(viol.column_names)
    assert viol.schema.field("excess").type == "double"
    csv_rows = (tmp_path / "x" / "E002.samples.csv").read_text().splitlines()
    assert len(csv_rows) == n + 1


def test_learn_names_labelled_logs_without_error_labels_and_takes_their_clips_as_error_free(suturing, tmp_path):
    """A training set mixing trials with and without /labels/error: learn warns, naming the
    trial without them, and the constraints hold every one of its clips besides the others'
    error-free ones (the forests learn from the labelled trials only)."""
    from ctxlog.log import rewrite

    task, out = suturing
    bare = tmp_path / "Suturing_D001.mcap"  # D001 as it would be converted without errors/D001.csv
    rewrite(out / "Suturing_D001.mcap", bare,
            drop=lambda t: t in (Topic.LABEL_ERROR, Topic.LABEL_ERROR_CLIPS))
    with LogReader(bare) as r:
        assert not r.has(Topic.LABEL_ERROR) and r.has(Topic.LABEL_GESTURE)
    logs = [out / "Suturing_B002.mcap", out / "Suturing_C001.mcap", bare]
    mpath = tmp_path / "m.json"
    res = CliRunner().invoke(app, ["learn", *map(str, logs), "-o", str(mpath), "--no-vision", "--margins", "0,1"])
    assert res.exit_code == 0, res.output
    said = " ".join(res.output.split())
    assert "1 of the labelled logs has no executional-error labels (/labels/error): Suturing_D001.mcap" in said
    assert "taken as error-free" in said and "and every clip of the 1 log without such labels" in said
    from ctxlog.analysis import load_model

    model = load_model(mpath)
    counts = model.calibration.error_labels
    labelled = [_csv_clips(task / "errors" / f"{p.stem}.csv") for p in logs[:2]]
    assert counts["logs_with_error_labels"] == 2 and counts["logs_without_error_labels"] == ["Suturing_D001.mcap"]
    assert counts["error_free_clips"] == sum(1 - c[3] for cs in labelled for c in cs)
    # per gesture: the error-free clips' samples of B002 and C001 plus every clip sample of D001
    clips = {"Suturing_B002": labelled[0], "Suturing_C001": labelled[1],
             "Suturing_D001": _csv_clips(task / "errors" / "Suturing_D001.csv")}
    expect = _clip_samples(task, clips, lambda trial, err: not err or trial == "Suturing_D001")
    assert _constraint_samples(model) == expect


def test_error_evaluation_rows_on_real_suturing(suturing):
    _, out = suturing
    # two trials of each of the four subjects (the whole task takes minutes with the gated segmenter)
    by_subject: dict[str, list] = {}
    for p in sorted(out.glob("*.mcap")):
        by_subject.setdefault(p.stem.split("_")[-1][0], []).append(p)
    logs = [p for ps in by_subject.values() for p in ps[:2]]
    ev = evaluate_errors(logs)
    sizes = {ev.rows[r]["n"] for r in ROWS}
    assert len(sizes) == 1  # every row scores the same windows
    allw = ev.rows["all windows erroneous"]
    assert allw["recall"] == 1.0 and allw["mcc"] == 0.0
    assert 0.4 < allw["precision"] < 0.7  # about half the windows are erroneous
    # with ground-truth gestures, whole-gesture evidence separates erroneous clips from safe ones
    assert ev.rows["ctxlog detector, offline, oracle gestures"]["mcc"] > 0.2
    assert set(ev.thresholds) == {"B", "C", "D", "E"}
    assert set(ev.segmentation) == {p.stem for p in logs}
    assert ev.label_copies == [] and ev.to_dict()["label_copies"] == []  # no copied transcription here


def test_log_normalized_segmenter_ignores_where_the_tools_work(suturing):
    """A surgeon working 3 cm elsewhere is segmented the same with per-log normalization (the
    raw features see a different place); a model file without the option loads as before."""
    import dataclasses

    from ctxlog.analysis.features import load_track
    from ctxlog.analysis.segment import make_segmenter, segmenter_from_json

    _, out = suturing
    tracks = [load_track(p) for p in sorted(out.glob("Suturing_[CD]*.mcap"))]
    held = load_track(out / "Suturing_E002.mcap")
    shift = np.array([0.03, -0.02, 0.01])
    moved = dataclasses.replace(held, arms={a: dataclasses.replace(k, position=k.position + shift)
                                            for a, k in held.arms.items()})
    seg = make_segmenter("hmm", normalize="log").fit(tracks, [t.labels for t in tracks])
    for a, b in zip(seg.predict_both(held), seg.predict_both(moved), strict=True):
        assert np.mean(a == b) > 0.999
    raw = make_segmenter("hmm", normalize="none").fit(tracks, [t.labels for t in tracks])
    assert np.mean(raw.predict(held) == raw.predict(moved)) < 0.99
    doc = raw.to_json()
    del doc["params"]["normalize"], doc["params"]["warmup_s"]
    old = segmenter_from_json(doc)
    assert old.normalize == "none"
    np.testing.assert_array_equal(old.predict(held), raw.predict(held))


def test_a_damaged_error_detector_in_a_model_file_is_refused(suturing, tmp_path):
    from ctxlog.analysis import load_model
    from ctxlog.errors import ModelError

    _, out = suturing
    model = learn([out / f"Suturing_{t}.mcap" for t in ("B002", "C001", "D001")], margins=(0.0, 1.0), vision=False)
    good = tmp_path / "m.json"
    model.save(good)
    doc = json.loads(good.read_text())
    tree = doc["state"]["error_detector"]["state"]["forests_"]["causal"][0]
    inner = next(i for i, c in enumerate(tree["left"]) if c >= 0)
    for key, value in (("feature", 10**6), ("left", inner), ("threshold", None)):
        bad = json.loads(good.read_text())
        bad["state"]["error_detector"]["state"]["forests_"]["causal"][0][key][inner] = value
        path = tmp_path / f"bad_{key}.json"
        path.write_text(json.dumps(bad))
        with pytest.raises(ModelError, match=r"bad_\w+\.json"):
            load_model(path)
    assert load_model(good).errors is not None
