"""Readable results on a converted real JIGSAWS trial (issue #18, item 4): gesture names and
"unlabelled" wherever a person reads them (``ctxlog annotate`` and its ``--json``, the audit's
index and its HTML/markdown/CSV report), and a violation that runs on over a change of gesture
counted as one incident that names both gestures."""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.analysis import learn
from ctxlog.audit import AuditOptions, Index, run_audit
from ctxlog.cli.app import app
from ctxlog.log import Analysis, LogReader, decoding_of
from ctxlog.log.schemas import GESTURES, UNLABELLED_NAME

pytestmark = [pytest.mark.shared, pytest.mark.slow]

TRAIN = ("E001", "E002", "G001", "H003")  # four subjects' demonstrations
TRIAL = "E003"                            # the trial that is annotated and audited
READABLE = {f"G{g} {d}" for g, d in GESTURES.items()} | {UNLABELLED_NAME}


def _cli(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(app, list(args))
    return res.exit_code, res.stdout, res.stderr


@pytest.fixture(scope="module")
def jigsaws(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Five real knot-tying trials converted with `ctxlog convert`, and a model learned from four,
    with the Gaussian emissions: they decode the frames before the first gesture as "unlabelled"
    (the boosted ones never choose it), so the name shows up where a person reads it."""
    src = shared_data / "JIGSAWS_Knot_Tying" / "kinematics" / "AllGestures"
    d = tmp_path_factory.mktemp("jigsaws_readable")
    out: dict[str, Path] = {}
    for t in (*TRAIN, TRIAL):
        code, stdout, stderr = _cli("convert", str(src / f"Knot_Tying_{t}.txt"), "-o", str(d / f"{t}.mcap"))
        assert code == 0, stdout + stderr
        out[t] = d / f"{t}.mcap"
    model = d / "model.json"
    learn([out[t] for t in TRAIN], vision=False, segmenter_params={"emission": "gaussian"}).save(model)
    out["model"] = model
    return out


def _readable(name: str) -> bool:
    """A subtask cell as a person reads it: known gesture names and "unlabelled", joined by " -> "."""
    return all(part in READABLE for part in name.split(" -> "))


def test_annotate_prints_gesture_names_and_unlabelled(jigsaws: dict[str, Path], tmp_path: Path) -> None:
    # margin 0: the demonstrations' own spread, so that this trial has violations to show
    code, text, err = _cli("annotate", str(jigsaws[TRIAL]), "-m", str(jigsaws["model"]), "-o",
                           str(tmp_path / "a.mcap"), "--margin", "0")
    assert code == 0, text + err
    flat = " ".join(text.split())
    assert "subtasks (offline): unlabelled @0.000s | G" in flat  # the trial starts before its first gesture
    named = re.findall(r"\bG(\d+) ([A-Z][a-z]+)", flat)
    assert len(named) >= 5 and all(GESTURES[int(g)].split()[0] == w for g, w in named), named
    # no bare gesture code and no -1 in a table cell or the subtask list
    # (a code at the end of a line whose next line starts with its name is the console's word wrap)
    bare = [m for m in re.finditer(r"\bG(\d+)\b(?=\s*(?:│|\||@|->|$))", text, re.MULTILINE)
            if not (text[m.end():m.end() + 1] in (" ", "\n") and "\n" in text[m.end():m.end() + 3]
                    and text[m.end():].lstrip().startswith(GESTURES.get(int(m.group(1)), "\0")))]
    assert not bare, [repr(text[max(0, m.start() - 200):m.end() + 200]) for m in bare]
    assert not re.search(r"(?:│|\|)\s*-1\s*(?:│|\||$)", text, re.MULTILINE), text
    assert "'-1'" not in text and "unlabelled" in text

    code, out, err = _cli("annotate", str(jigsaws[TRIAL]), "-m", str(jigsaws["model"]), "-o",
                          str(tmp_path / "b.mcap"), "--margin", "0", "--json")
    assert code == 0, out + err
    doc = json.loads(out)
    spans = doc["subtasks"]["offline"] + doc["subtasks"]["causal"]
    assert spans and all(_readable(s["name"]) for s in spans), {s["name"] for s in spans}
    assert any(s["id"] == -1 and s["name"] == UNLABELLED_NAME for s in spans)
    vs = doc["violations"]
    assert vs
    for v in vs:
        assert _readable(v["subtask_name"]) and all(_readable(n) for n in v["subtask_names"]), v
    assert any(len(v["subtask_names"]) > 1 for v in vs), "expected a violation over a change of gesture"
    for p, by in doc["violations_by"].items():  # counted once, under the gesture where it began
        assert all(_readable(k) for k in by["by_subtask"]), by
        assert sum(by["by_subtask"].values()) == sum(v["decoding"] == p for v in vs)


def test_audit_index_and_report_name_gestures_and_count_incidents_once(
        jigsaws: dict[str, Path], tmp_path: Path) -> None:
    arch = tmp_path / "archive"
    arch.mkdir()
    shutil.copy(jigsaws[TRIAL], arch / f"{TRIAL}.mcap")
    out = tmp_path / "audit"
    s = run_audit(arch, jigsaws["model"], out, workers=1, options=AuditOptions(margin=0.0, vision=False))
    assert (s.sources, s.processed, s.errors) == (1, 1, 0)

    with Index(out / "audit.sqlite", readonly=True) as ix:
        (log,) = ix.rows("SELECT * FROM v_logs")
        viol = list(ix.rows("SELECT * FROM violations"))
        subs = list(ix.rows("SELECT * FROM subtasks"))
    # the violation events the annotated log holds, one per incident
    with LogReader(log["annotated"]) as r:
        events = [e for e in r.events(Analysis.VIOLATIONS)]
    assert events
    per_decoding: dict[str, int] = {}
    for e in events:
        per_decoding[decoding_of(e.metadata)] = per_decoding.get(decoding_of(e.metadata), 0) + 1
    across = [e for e in events if " -> " in e.metadata["subtasks"]]
    assert across, "expected a violation that continues over a change of gesture"

    # index: one count per event (an incident over a boundary is not counted twice), named by all it spans
    counted: dict[str, int] = {}
    for v in viol:
        counted[v["decoding"]] = counted.get(v["decoding"], 0) + v["count"]
    assert counted == per_decoding
    assert log["n_violations"] == per_decoding["offline"]
    assert all(_readable(v["subtask"]) for v in viol), {v["subtask"] for v in viol}
    for e in across:
        a, b = e.metadata["subtasks"].split(" -> ")[:2]
        assert _readable(a) and _readable(b) and a != b
        row = [v for v in viol if v["subtask"].startswith(f"{a} -> {b}") and v["parameter"] == e.metadata["parameter"]
               and v["arm"] == e.metadata["arm"] and v["decoding"] == decoding_of(e.metadata)]
        assert len(row) == 1 and row[0]["count"] >= 1, (e.metadata, viol)
    assert subs and all(_readable(x["subtask"]) for x in subs), {x["subtask"] for x in subs}
    assert any(x["subtask"] == UNLABELLED_NAME for x in subs)

    # the report a person reads: names, never a bare code or -1
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    rows = list(csv.DictReader(io.StringIO((out / "report.csv").read_text())))
    assert f"G12 {GESTURES[12]}" in html and UNLABELLED_NAME in html
    first = min((v for v in viol if v["decoding"] == "offline"), key=lambda v: v["first_s"])
    assert f"in '{first['subtask']}' at {first['first_s']:.2f} s" in md
    assert len(rows) == 1 and f"in '{first['subtask']}'" in rows[0]["where"]
    assert int(rows[0]["n_violations"]) == per_decoding["offline"]
    for text in (html, md, (out / "report.csv").read_text()):
        assert not re.search(r"'G\d+'|'-1'|>G\d+<|>-1<|\bG\d+ ×", text)
