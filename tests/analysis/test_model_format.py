"""Model files across formats: a format-1 file written by the former ``ctxlog learn`` (1ec0e16)
loads, migrates and annotates exactly as that code did; its calibration's missing keys take the
former rules; risk models fitted on its annotations still apply. A format-5 file (e864b3f: the
boosted trees' node arrays as lists of numbers) annotates bit for bit as that code did and
migrates to the packed arrays of formats 6 and later with the same bits."""

from __future__ import annotations

import base64
import hashlib
import json
import lzma
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import annotate_log, load_model
from ctxlog.analysis.model import FORMAT, FORMER_RULE, Calibration
from ctxlog.analysis.risk import FailureRisk
from ctxlog.errors import ModelError
from ctxlog.log import Attachment, LogReader, Meta

from .test_risk import DROPS, HARMLESS, drop_time

DATA = Path(__file__).parent / "data"
FORMAT1 = DATA / "model_format1.json"  # ctxlog learn S1_T1 S2_T1 S3_T1 --no-vision --margins 0,1,3, at 1ec0e16
# ctxlog learn S1_T1 S2_T1 --no-vision --margins 0,1,3 at e864b3f (model format 5), xz-compressed (data/README.md)
FORMAT5_XZ = DATA / "model_format5.json.xz"
FORMAT5_SHA256 = "2c4cfdf701748865957b76c2bf0a76cbff8956861adf5f9d1a5f17fc5482d5b5"  # of the file as written
EXPECTED5 = json.loads((DATA / "model_format5.expected.json").read_text())  # what e864b3f's annotate gave
TREE_ARRAYS = {"left": "<i8", "right": "<i8", "feature": "<i8", "threshold": "<f8", "value": "<f8"}


def _renamed(x):  # type: ignore[no-untyped-def]
    """The former code's summary with its key ``path`` (a decoding) named ``decoding``, as now."""
    if isinstance(x, dict):
        return {("decoding" if k == "path" and v in ("offline", "causal") else k): _renamed(v) for k, v in x.items()}
    return [_renamed(v) for v in x] if isinstance(x, list) else x


EXPECTED = _renamed(json.loads((DATA / "model_format1.expected.json").read_text()))


def _summary(s, like: dict | None = None) -> dict:  # type: ignore[no-untyped-def]
    """The annotate summary as JSON without paths and hash; with ``like``, only its keys (what
    the former code reported: keys added since are not compared)."""
    d = json.loads(json.dumps(s.to_dict()))
    for k in ("input", "output", "model_sha256"):
        d.pop(k)
    if like is not None:
        assert set(like) <= set(d), sorted(set(like) - set(d))
        d = {k: d[k] for k in like}
    return d


@pytest.mark.parametrize("run", sorted(EXPECTED["runs"]))
def test_a_format1_file_annotates_as_the_code_that_wrote_it(sample_logs: Path, tmp_path: Path, run: str) -> None:
    assert json.loads(FORMAT1.read_text())["format"] == 1
    model = load_model(FORMAT1)
    log, margin = run.split("@")
    s = annotate_log(sample_logs / f"{log}.mcap", tmp_path / "a.mcap", model,
                     margin=margin if margin == "auto" else float(margin), vision=False)
    assert _summary(s, EXPECTED["runs"][run]) == EXPECTED["runs"][run]
    # it is known by the hash the former code gave it, and by its own (format-2) content hash
    assert model.read_sha256 == EXPECTED["model_sha256"] != model.sha256
    assert model.identities == [model.sha256, EXPECTED["model_sha256"]]


def test_a_format1_file_migrates_to_the_current_format_and_round_trips(sample_logs: Path, tmp_path: Path) -> None:
    old = load_model(FORMAT1)
    p = old.save(tmp_path / "m2.json")
    doc = json.loads(p.read_text())
    assert doc["format"] == FORMAT == 7 and doc["state"]["constraints"]["format"] == 2
    assert doc["state"]["segmenter"]["state"]["members_"] is None  # written before the ensemble: one segmenter
    assert doc["state"]["segmenter"]["state"]["gate_"] is None  # written before the grasper gate: none
    assert doc["state"]["segmenter"]["state"]["boost_"] is None  # and before boosted emissions: Gaussian
    assert doc["state"]["segmenter"]["params"]["emission"] == "gaussian"
    assert doc["state"]["segmenter"]["params"]["relative"] is False  # and before the relative features
    # the label names, arrays in memory, are written back as the file had them (keys, order)
    names1 = json.loads(FORMAT1.read_text())["state"]["segmenter"]["state"]["names_"]
    assert list(doc["state"]["segmenter"]["state"]["names_"].items()) == list(names1.items())
    assert old.segmenter.labels_.tolist() == [int(k) for k in names1] and old.segmenter.label_name(3) == names1["3"]
    cons = doc["state"]["constraints"]["state"]
    assert np.asarray(cons["stats_"], float).shape[:2] == (len(cons["subtasks_"]), len(cons["arms_"]))
    new = load_model(p)
    assert new.read_sha256 == "" and new.sha256 == old.sha256 and new.identities == [old.sha256]
    assert new.calibration == old.calibration
    for k in (0.0, 1.0, {"left.grasper": 2.0}):
        np.testing.assert_array_equal(new.constraints.bounds(k), old.constraints.bounds(k))
        for side in ("head", "tail"):
            for (a, b), (c, d) in zip(new.constraints.edge_tables(k, side, new.constraints.subtasks_),
                                      old.constraints.edge_tables(k, side, old.constraints.subtasks_), strict=True):
                np.testing.assert_array_equal(a, c)
                np.testing.assert_array_equal(b, d)
    log = sample_logs / "F1_grasper_open.mcap"
    s_old = annotate_log(log, tmp_path / "a.mcap", old, margin=1.0, vision=False)
    s_new = annotate_log(log, tmp_path / "b.mcap", new, margin=1.0, vision=False)
    assert _summary(s_new) == _summary(s_old)
    assert _summary(s_new, EXPECTED["runs"]["F1_grasper_open@1"]) == EXPECTED["runs"]["F1_grasper_open@1"]


def test_calibration_of_older_files_takes_the_former_rules() -> None:
    doc = json.loads(FORMAT1.read_text())
    cal = doc["state"]["calibration"]
    assert Calibration.from_json(cal).edges  # the fixture was calibrated with the boundary rule
    for k in ("boundary_rule", "transition_windows", "subtask_duration_s", "tolerance_ms", "default_margin_sd"):
        cal.pop(k)
    old = Calibration.from_json(cal, tolerance_ms=250.0)
    assert (old.edges, old.rule, old.transition_windows, old.min_duration_s) == (False, FORMER_RULE, None, None)
    assert old.tolerance_ms == {"offline": 250.0, "causal": 250.0} and old.default_margin_sd == 1.0
    assert Calibration.from_json({**cal, "tolerance_ms": {"causal": 120.0}}).tolerance_ms == \
        {"offline": 300.0, "causal": 120.0}
    assert Calibration.from_json(cal).tolerance_ms == {"offline": 300.0, "causal": 300.0}
    # the JSON object written back reads as the same calibration
    again = Calibration.from_json(json.loads(json.dumps(old.to_json(), allow_nan=False)))
    assert again == old


def test_a_risk_model_fitted_on_the_former_annotations_still_applies(sample_logs: Path, tmp_path: Path) -> None:
    log = sample_logs / "F1_grasper_open.mcap"

    def risk(sha: str) -> FailureRisk:
        return FailureRisk().fit(HARMLESS + DROPS, [None] * 4 + [drop_time(x) for x in (0.8, 1.0, 1.2)],
                                 context={"model_sha256": [sha], "margin": "1"})

    annotate_log(log, tmp_path / "a.mcap", FORMAT1, margin=1.0, vision=False, risk=risk(EXPECTED["model_sha256"]))
    with pytest.raises(ModelError, match="fitted on violations of context model"):
        annotate_log(log, tmp_path / "b.mcap", FORMAT1, margin=1.0, vision=False, risk=risk("0" * 64))
    assert not (tmp_path / "b.mcap").exists()


def test_a_damaged_format1_file_is_refused_with_its_key_path(tmp_path: Path) -> None:
    doc = json.loads(FORMAT1.read_text())
    k = next(iter(doc["state"]["constraints"]["state"]["stats_"][0]["stats"]))
    doc["state"]["constraints"]["state"]["stats_"][0]["stats"][k]["sd"] = -0.5
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=rf"bad\.json: invalid model file .*stats_\[0\]\.stats\.{k}\.sd"):
        load_model(p)
    doc["format"] = 8
    p.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match="model format 8; this ctxlog reads formats 1, 2, 3, 4, 5, 6, 7"):
        load_model(p)


def test_statistics_at_the_edge_of_the_float_range_are_refused_not_written_as_infinity(tmp_path: Path) -> None:
    doc = json.loads(load_model(FORMAT1).dumps())
    row = doc["state"]["constraints"]["state"]["stats_"][0][0]
    row[0], row[3] = -1.7e308, 1e308  # min and sd finite, but min - k sd is not
    p = tmp_path / "huge.json"
    p.write_text(json.dumps(doc))
    m = load_model(p)  # every number is finite: the schema passes it
    np.testing.assert_array_equal(m.constraints.bounds(0.0)[0, 0], [-1.7e308, m.constraints.stats_[0, 0, 1]])
    with pytest.raises(ModelError, match=r"bounds of left\.x in subtask \d+ overflow at 1 sd"):
        m.constraints.bounds(1.0)


@pytest.fixture()
def format5(tmp_path: Path) -> Path:
    """The format-5 model file as e864b3f's ``ctxlog learn`` wrote it (byte for byte)."""
    raw = lzma.decompress(FORMAT5_XZ.read_bytes())
    assert hashlib.sha256(raw).hexdigest() == FORMAT5_SHA256
    p = tmp_path / "model_format5.json"
    p.write_bytes(raw)
    return p


def _channel_sha256(path: Path) -> dict[str, str]:
    """sha256 per /ctxlog/ channel of its messages' (log time, publish time, bytes), as
    data/write_model_format5_expected.py computes it."""
    from mcap.reader import make_reader

    out: dict[str, hashlib._Hash] = {}
    with path.open("rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            if ch.topic.startswith("/ctxlog/"):
                out.setdefault(ch.topic, hashlib.sha256()).update(
                    msg.log_time.to_bytes(8, "little") + msg.publish_time.to_bytes(8, "little") + msg.data)
    return {k: v.hexdigest() for k, v in sorted(out.items())}


# numpy picks its float64 kernels (exp, log, sums) by CPU, and its AVX-512 ones round some results
# differently from its AVX2 ones. The expectations were written on an AVX2 machine; with AVX-512 one
# /ctxlog/subtask_causal message of F1_grasper_open differs (measured: a span's confidence, 0.99226,
# in its last two bits; the labels and every other channel are the same). The annotate runs in a child held
# to numpy's AVX2 kernels (NPY_DISABLE_CPU_FEATURES) and OpenBLAS's Haswell ones, so the comparison is bit
# for bit on any x86-64 machine with AVX2; data/README.md says how the expectations were written.
# numpy >= 2.4 names its AVX-512 dispatch groups X86_V4, AVX512_ICL, AVX512_SPR; earlier numpy 2 AVX512F,
# AVX512_SKX, ...: both sets are named (numpy warns of the names it does not dispatch on), and the child
# checks that AVX-512 is off before it annotates
PINNED_KERNELS = {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_KNL AVX512_KNM "
                                              "AVX512_SKX AVX512_CLX AVX512_CNL",
                  "OPENBLAS_CORETYPE": "Haswell"}
_ANNOTATE_CHILD = """
import json, sys
from pathlib import Path
from numpy._core._multiarray_umath import __cpu_features__ as cpu
assert not cpu.get("X86_V4", cpu.get("AVX512F")), "numpy still dispatches to AVX-512"
from ctxlog.analysis import annotate_log, load_model
model = load_model(Path(sys.argv[1]))
s = annotate_log(Path(sys.argv[2]), Path(sys.argv[3]), model)
print(json.dumps({"summary": s.to_dict(), "read_sha256": model.read_sha256, "sha256": model.sha256,
                  "identities": model.identities, "gate": model.segmenter.gate_ is not None}))
"""


def _has_avx2() -> bool:
    try:
        return platform.machine() in ("x86_64", "AMD64") and " avx2" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not _has_avx2(), reason="the expectations hold for numpy's x86-64 AVX2 kernels; "
                                            "this CPU has none (see PINNED_KERNELS)")
@pytest.mark.parametrize("log", sorted(EXPECTED5["runs"]))
def test_a_format5_file_annotates_bit_for_bit_as_the_code_that_wrote_it(sample_logs: Path, tmp_path: Path,
                                                                       format5: Path, log: str) -> None:
    assert json.loads(format5.read_text())["format"] == 5
    out = tmp_path / "a.mcap"
    child = subprocess.run([sys.executable, "-c", _ANNOTATE_CHILD, str(format5), str(sample_logs / f"{log}.mcap"),
                            str(out)],
                           env={**os.environ, **PINNED_KERNELS}, capture_output=True, text=True, check=False)
    assert child.returncode == 0, child.stderr
    got = json.loads(child.stdout.splitlines()[-1])
    assert got["gate"]  # a format-5 model has the grasper gate
    want = dict(EXPECTED5["runs"][log])
    assert _channel_sha256(out) == want.pop("channel_sha256")  # every analysis channel, the same bytes
    assert want.pop("model_sha256") == EXPECTED5["model_sha256"]
    summary = got["summary"]
    assert set(want) <= set(summary) and {k: summary[k] for k in want} == want
    # known by the hash e864b3f gave it (risk models fitted on its annotations record that one) and by
    # the hash of its current-format JSON, which the annotation records
    assert got["read_sha256"] == EXPECTED5["model_sha256"] != got["sha256"] == summary["model_sha256"]
    assert got["identities"] == [got["sha256"], EXPECTED5["model_sha256"]]


def test_a_format5_file_migrates_to_packed_tree_arrays_with_the_same_bits(sample_logs: Path, tmp_path: Path,
                                                                         format5: Path) -> None:
    doc5 = json.loads(format5.read_text())
    old = load_model(format5)
    p = old.save(tmp_path / "m7.json")
    doc6 = json.loads(p.read_text())
    assert doc6["format"] == FORMAT == 7 and doc6["state"]["segmenter"]["format"] == 7
    seg5, seg6 = doc5["state"]["segmenter"]["state"], doc6["state"]["segmenter"]["state"]
    assert "members_" not in seg5 and seg6["members_"] is None  # before the ensemble: one segmenter, as written
    for where5, where6 in ((seg5["boost_"], seg6["boost_"]),  # the segmenter's trees and its gate's
                           (seg5["gate_"]["stage1"]["state"]["boost_"], seg6["gate_"]["stage1"]["state"]["boost_"])):
        for k, dtype in TREE_ARRAYS.items():
            assert isinstance(where5[k], list) and set(where6[k]) == {"dtype", "base64"} and where6[k]["dtype"] == dtype
            packed = np.frombuffer(base64.b64decode(where6[k]["base64"]), dtype)
            listed = np.asarray(where5[k], dtype)  # the decimal text e864b3f wrote, parsed
            assert packed.tobytes() == listed.tobytes()  # bit for bit, every value
        # the other keys as they were
        assert {k: v for k, v in where6.items() if k not in TREE_ARRAYS} == \
            {k: v for k, v in where5.items() if k not in TREE_ARRAYS}
    new = load_model(p)
    assert new.read_sha256 == "" and new.identities == [new.sha256] == [old.sha256]
    for a, b in ((old.segmenter.boost_, new.segmenter.boost_),
                 (old.segmenter.gate_.stage1.boost_, new.segmenter.gate_.stage1.boost_)):
        for k in TREE_ARRAYS:
            x, y = getattr(a, k), getattr(b, k)
            assert x.dtype == y.dtype and x.flags.writeable == y.flags.writeable and x.tobytes() == y.tobytes()
    # the annotation attaches the model's compact JSON: the file's content, its sha256 recorded beside it
    out = tmp_path / "a.mcap"
    s = annotate_log(sample_logs / "F1_grasper_open.mcap", out, new, vision=False)
    with LogReader(out) as r:
        att = r.attachments()[Attachment.MODEL]
        meta = r.metadata()[Meta.ANNOTATION]
    assert att.decode() == new.compact_json()[0] and json.loads(att) == doc6 == new.to_json()
    assert hashlib.sha256(att).hexdigest() == new.sha256 == meta["model_sha256"] == s.model_sha256
    (tmp_path / "from_attachment.json").write_bytes(att)
    again = load_model(tmp_path / "from_attachment.json")
    assert again.sha256 == new.sha256 and again.segmenter.boost_.threshold.tobytes() == new.segmenter.boost_.threshold.tobytes()


@pytest.mark.parametrize(("change", "message"), [
    (lambda a: {**a, "base64": a["base64"][:-4] + "!!!!"}, r"boost_\.threshold: packed array: not base64 text"),
    (lambda a: {**a, "base64": base64.b64encode(base64.b64decode(a["base64"])[:-3]).decode()},
     r"boost_\.threshold: packed array of \d+ bytes, not a whole number of <f8 values"),
    (lambda a: {**a, "dtype": "<f4"}, r"boost_\.threshold: expected a list of numbers or a packed array"),
    (lambda a: {**a, "base64": base64.b64encode(base64.b64decode(a["base64"])[:-8]).decode()},
     r"boost_: malformed boosted trees \(node arrays of one length"),
    (lambda a: {**a, "base64": base64.b64encode(np.full(len(base64.b64decode(a["base64"])) // 8, np.nan).tobytes()
                                                ).decode()},
     r"boost_: malformed boosted trees .*finite numbers"),
])
def test_a_damaged_packed_tree_array_is_refused_with_its_key_path(tmp_path: Path, format5: Path, change,  # type: ignore[no-untyped-def]
                                                                   message: str) -> None:
    doc = json.loads(load_model(format5).dumps())
    boost = doc["state"]["segmenter"]["state"]["boost_"]
    boost["threshold"] = change(boost["threshold"])
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=rf"bad\.json: .*{message}"):
        load_model(p)


def test_a_format5_tree_list_of_the_wrong_shape_is_refused(tmp_path: Path, format5: Path) -> None:
    doc = json.loads(format5.read_text())
    boost = doc["state"]["segmenter"]["state"]["boost_"]
    boost["left"] = [boost["left"]]  # nested one level too deep: not a node array
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=r"bad\.json: .*boost_: malformed boosted trees \(node arrays of one length"):
        load_model(p)
