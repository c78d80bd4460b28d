"""JIGSAWS converter: all 13 real Knot_Tying trials, plus a built task folder with videos."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import converters
from converters import BadInputError, StrictModeError
from converters.jigsaws import JIGSAWS_T0_NS, trials
from ctxlog.log import LogReader, Topic

from .fixtures import write_video

pytestmark = pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")

EXPECTED = {"E001": (1592, "E", 18), "E002": (1297, "E", 19), "E003": (1413, "E", 22),
            "E004": (1371, "E", 18), "E005": (1257, "E", 21), "G001": (2369, "N", 9),
            "G002": (2282, "N", 11), "G005": (1696, "N", 11), "H003": (1635, "N", 12),
            "H004": (2251, "N", 22), "H005": (1952, "N", 18), "I001": (2329, "N", 9),
            "I003": (2063, "N", 8)}


def _spans(path):
    out = []
    for line in path.read_text().splitlines():
        if line.strip():
            s, e, g = line.split()
            out.append((int(s), int(e), int(g[1:])))
    return out


def test_all_real_knot_tying_trials(shared_data, tmp_path):
    task = shared_data / "JIGSAWS_Knot_Tying"
    assert converters.detect(task) == "jigsaws"
    rep = converters.convert(task, tmp_path / "out")
    assert len(rep.parts) == 13
    for kin_file in trials(task):
        trial = kin_file.stem
        n_rows, skill, grs = EXPECTED[trial.rsplit("_", 1)[1]]
        raw = np.loadtxt(kin_file)
        assert raw.shape == (n_rows, 76)
        with LogReader(tmp_path / "out" / f"{trial}.mcap") as r:
            sl = r.kinematics(Topic.KIN_LEFT)
            sr = r.kinematics(Topic.KIN_RIGHT)
            ml = r.kinematics(Topic.KIN_MASTER_LEFT)
            mr = r.kinematics(Topic.KIN_MASTER_RIGHT)
            gest = r.labels(Topic.LABEL_GESTURE)
            prov = r.metadata()["ctxlog.provenance"]
            gmeta = next(c for c in r.channels() if c.topic == Topic.LABEL_GESTURE).metadata
        assert len(sl) == len(sr) == len(ml) == len(mr) == n_rows
        # times: frame k (1-based) at t0 + (k-1)/30 s
        expect_t = JIGSAWS_T0_NS + np.round(np.arange(n_rows) * 1e9 / 30).astype(np.int64)
        np.testing.assert_array_equal(sl.t_ns, expect_t)
        # values: columns 39-57 slave left, 58-76 slave right, 1-19 / 20-38 masters
        for kin, c0 in ((ml, 0), (mr, 19), (sl, 38), (sr, 57)):
            np.testing.assert_allclose(kin.position, raw[:, c0:c0 + 3])
            np.testing.assert_allclose(kin.linear_velocity, raw[:, c0 + 12:c0 + 15])
            np.testing.assert_allclose(kin.angular_velocity, raw[:, c0 + 15:c0 + 18])
            np.testing.assert_allclose(kin.grasper_angle, raw[:, c0 + 18])
            R = Rotation.from_quat(kin.orientation).as_matrix().reshape(-1, 9)
            np.testing.assert_allclose(R, raw[:, c0 + 3:c0 + 12], atol=2e-3)
        # gestures against the transcription text
        spans = _spans(task / "transcriptions" / f"{trial}.txt")
        ids = gest.at(expect_t)
        expect_ids = np.full(n_rows, -1)
        for s, e, g in spans:
            expect_ids[s - 1:e] = g
        np.testing.assert_array_equal(ids, expect_ids)
        got = [(round((a - JIGSAWS_T0_NS) * 30 / 1e9) + 1,
                round((b - JIGSAWS_T0_NS) * 30 / 1e9), g) for a, b, g in gest.spans()]
        assert got == spans
        assert gest.names[13] == "G13"
        assert json.loads(gmeta["descriptions"])["G13"] == "Making C loop around right hand"
        assert prov["skill_level"] == skill and json.loads(prov["grs"]) == grs
        assert prov["subject"] == trial.rsplit("_", 1)[1][0] and prov["task"] == "Knot_Tying"
        assert len(json.loads(prov["source_files"])) == 3


def _mini_task(tmp_path, shared_data, trial="Knot_Tying_E001", rows=90):
    task = tmp_path / "Knot_Tying"
    (task / "kinematics" / "AllGestures").mkdir(parents=True)
    (task / "transcriptions").mkdir()
    src = shared_data / "JIGSAWS_Knot_Tying"
    lines = (src / "kinematics" / "AllGestures" / f"{trial}.txt").read_text().splitlines()[:rows]
    (task / "kinematics" / "AllGestures" / f"{trial}.txt").write_text("\n".join(lines) + "\n")
    (task / "transcriptions" / f"{trial}.txt").write_bytes(b"1 40 G1 \r\n41 95 G12 \r\n")
    shutil.copy(src / "meta_file_Knot_Tying.txt", task)
    return task, task / "kinematics" / "AllGestures" / f"{trial}.txt"


def test_videos_and_t0_option(shared_data, tmp_path):
    task, kin = _mini_task(tmp_path, shared_data)
    (task / "video").mkdir()
    write_video(task / "video" / "Knot_Tying_E001_capture1.avi", 90)
    write_video(task / "video" / "Knot_Tying_E001_capture2.avi", 90)
    t0 = 1_600_000_000 * 10**9
    rep = converters.convert(kin, tmp_path / "e1.mcap", t0_ns=t0, video=None)  # as the CLI passes it
    assert rep.rows["/camera/capture1"] == rep.rows["/camera/capture2"] == 90
    # transcription end 95 > 90 rows: clipped and reported
    assert any(r["kind"] == "clipped_gesture" for r in rep.repairs)
    with LogReader(tmp_path / "e1.mcap") as r:
        k = r.kinematics(Topic.KIN_LEFT)
        fr = list(r.frames("/camera/capture2"))
    assert k.t_ns[0] == t0 and [f.t_ns for f in fr] == k.t_ns.tolist()


def test_bad_rows(shared_data, tmp_path):
    task, kin = _mini_task(tmp_path, shared_data)
    lines = kin.read_text().splitlines()
    lines[10] = " ".join(lines[10].split()[:40])  # truncated row
    bad = lines[20].split()
    bad[5] = "nan"
    lines[20] = " ".join(bad)
    rot = lines[30].split()
    rot[41:50] = ["2.0"] * 9  # slave left rotation (columns 42-50) is not a rotation
    lines[30] = " ".join(rot)
    kin.write_text("\n".join(lines) + "\n")
    rep = converters.convert(kin, tmp_path / "b.mcap")
    bad_rot = next(r for r in rep.repairs if r["kind"] == "non_orthonormal_rotation")
    assert "(left)" in bad_rot["where"] and "lines 31" in bad_rot["detail"]
    where = {r["kind"]: r["where"] for r in rep.repairs}
    assert where["dropped_malformed_rows"].endswith("line 11")
    assert where["dropped_nan_rows"].endswith("line 21")
    assert rep.rows[Topic.KIN_LEFT] == 88
    with pytest.raises(StrictModeError, match="line 11"):
        converters.convert(kin, tmp_path / "s.mcap", strict=True)
    bad[7] = "x1"
    lines[20] = " ".join(bad)
    kin.write_text("\n".join(lines) + "\n")
    with pytest.raises(BadInputError, match=r"line 21 column 8: 'x1' is not a number"):
        converters.convert(kin, tmp_path / "c.mcap")
    assert not (tmp_path / "c.mcap").exists()
