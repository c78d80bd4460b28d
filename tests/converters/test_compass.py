"""COMPASS CSV converter: the real (mostly empty) MTRSAP file and built fixtures."""

from __future__ import annotations

import numpy as np
import pytest

import converters
from converters import EmptyDataError
from converters.jigsaws import JIGSAWS_T0_NS
from ctxlog.log import LogReader, Topic

from .fixtures import write_compass

pytestmark = pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")


def test_real_mtrsap_file_is_diagnosed(shared_data, tmp_path):
    src = shared_data / "MTRSAP" / "demo" / "Suturing" / "Suturing_S02_T01.csv"
    assert converters.detect(src) == "compass"
    with pytest.raises(EmptyDataError, match=r"9 of 5617 rows hold data \(rows 1-9\); "
                                             r"rows 10-5617 of 5617 are empty"):
        converters.convert(src, tmp_path / "c.mcap")
    assert not (tmp_path / "c.mcap").exists()
    rep = converters.convert(src, tmp_path / "c.mcap", data_rows_only=True)
    assert rep.rows[Topic.KIN_LEFT] == 9
    with LogReader(tmp_path / "c.mcap") as r:
        k = r.kinematics(Topic.KIN_LEFT)
        rh = r.labels("/labels/right_contact")
        assert "ctxlog.repairs" in r.metadata()
    np.testing.assert_allclose(k.position[0], [0.089398, 0.045767, -0.021503])
    np.testing.assert_allclose(k.grasper_angle, -0.874277)
    assert rh.ids[0] == 2 and rh.names[2] == "right_contact=2"


def test_compass_fixture_round_trip(tmp_path):
    src = write_compass(tmp_path / "Suturing_S01_T01.csv", n=60)
    rep = converters.convert(src, tmp_path / "s.mcap")
    assert rep.format == "compass" and not rep.repairs
    with LogReader(tmp_path / "s.mcap") as r:
        left = r.kinematics(Topic.KIN_LEFT)
        right = r.kinematics(Topic.KIN_RIGHT)
        hold = r.labels("/labels/left_holding")
        gest = r.labels(Topic.LABEL_GESTURE)
    t = JIGSAWS_T0_NS + np.round(np.arange(60) * 1e9 / 30).astype(np.int64)
    np.testing.assert_array_equal(left.t_ns, t)
    np.testing.assert_allclose(left.position[:, 0], 0.01 * np.arange(60))
    np.testing.assert_allclose(right.position[:, 0], 0.01 * np.arange(60) + 1)
    np.testing.assert_allclose(right.grasper_angle, 1.5)
    np.testing.assert_allclose(left.orientation, [[0, 0, 0, 1]] * 60)
    np.testing.assert_array_equal(hold.at(t), (np.arange(60) >= 30).astype(int))
    assert set(gest.names) >= {1, 2}


def test_partly_empty_fixture(tmp_path):
    src = write_compass(tmp_path / "x.csv", n=40, empty_from=25)
    with pytest.raises(EmptyDataError, match="rows 26-40 of 40 are empty"):
        converters.convert(src, tmp_path / "x.mcap")
    rep = converters.convert(src, tmp_path / "x.mcap", data_rows_only=True)
    assert rep.rows[Topic.KIN_LEFT] == 25


def test_non_numeric_cell(tmp_path):
    src = write_compass(tmp_path / "n.csv", n=20)
    lines = src.read_text().splitlines()
    cells = lines[5].split(",")
    cells[1] = "oops"
    lines[5] = ",".join(cells)
    src.write_text("\n".join(lines) + "\n")
    with pytest.raises(converters.BadInputError, match=r"line 6 column 2 \(PSML_position_y\): 'oops'"):
        converters.convert(src, tmp_path / "n.mcap")
