"""``/truth/events`` positions in m (``where``, ``release_at``, ``landed_at``, ``depth_m``), and
older logs (mm, ``depth_mm``, written by ctxlog 9282dbf: tests/sim/data/README.md) read in m."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ctxlog.evaluate.campaign import truth_outcome
from ctxlog.log import Kinematics, LogReader, Topic
from ctxlog.sim.task import Scene
from ctxlog.sim.world import collisions, event_si, parse_position, positions_in_m, simulate

from .test_world import _carry

DATA = Path(__file__).parent / "data"
OLD = {"F3_jump": DATA / "F3_jump_mm.mcap", "F1_grasper_open": DATA / "F1_grasper_open_mm.mcap"}
RES_M = 1e-5  # both formats keep 0.01 mm: "-135.21" mm and "-0.13521" m


def _truth(path: Path) -> tuple[dict[str, str], list]:
    with LogReader(path) as r:
        return dict(r.channel(Topic.TRUTH_EVENTS).metadata), r.events(Topic.TRUTH_EVENTS)


def test_collision_where_and_depth_in_m() -> None:
    """A tip pushed 12.3456 mm into the table: where = the first contact (m), depth_m = 0.01235."""
    sc = Scene()
    n = 400
    t = np.arange(n) / 1000.0
    z = sc.table_z + 0.01 - 0.0223456 * np.sin(np.pi * t / t[-1])  # lowest 12.3456 mm below the top
    pos = np.stack([np.full(n, -0.14), np.full(n, 0.03), z], 1)
    kin = Kinematics(t_ns=np.arange(n, dtype=np.int64) * 1_000_000, position=pos)
    (ev,) = collisions(kin, sc, "left")
    assert ev.type == "collision_table" and "depth_mm" not in ev.meta
    assert float(ev.meta["depth_m"]) == pytest.approx(sc.table_z - z.min(), abs=RES_M / 2)
    assert ev.meta["depth_m"] == f"{sc.table_z - z.min():.5f}"
    first = int(np.flatnonzero(z < sc.table_z)[0])
    np.testing.assert_allclose(parse_position(ev.meta.get("where", "")), pos[first], atol=RES_M / 2)


def test_release_and_landing_in_m() -> None:
    """Release at the tip (m) and landing on the table top + half a block (m)."""
    kin, sc = _carry(1.2)
    w = simulate(kin, sc)
    picked, dropped = w.events
    np.testing.assert_allclose(parse_position(picked.meta.get("where", "")), sc.block0, atol=RES_M / 2)
    landed = parse_position(dropped.meta.get("landed_at", ""))
    assert landed is not None and landed[2] == pytest.approx(sc.table_z + sc.block_size / 2, abs=RES_M / 2)
    np.testing.assert_allclose(landed, w.block_pos[-1], atol=RES_M / 2)
    rel = parse_position(dropped.meta.get("release_at", ""))
    assert rel is not None and np.linalg.norm(rel - w.block_pos[2500]) < 1e-3
    assert dropped.meta["where"] == "table" and parse_position(dropped.meta.get("where", "")) is None


def test_written_log_marks_its_units(demo_files: dict[str, Path]) -> None:
    meta, evs = _truth(demo_files["mcap"])
    assert positions_in_m(meta) and meta["units"].startswith("where=m")
    assert event_si(evs[0].metadata, meta) == evs[0].metadata  # already SI: unchanged
    assert all(abs(v) < 1.0 for e in evs for k in ("where", "release_at", "landed_at")
               if (p := parse_position(e.metadata.get(k, ""))) is not None for v in p)


@pytest.mark.parametrize("name", sorted(OLD))
def test_older_mm_log_reads_as_the_regenerated_sample_log(name: str, sample_logs: Path) -> None:
    """The events of a log written before the change (mm), read in m, are those of the sample log
    regenerated from the same seed (m): same keys, positions equal to the 0.01 mm both keep."""
    old_meta, old_evs = _truth(OLD[name])
    assert not positions_in_m(old_meta)
    assert any("depth_mm" in e.metadata or "release_at" in e.metadata for e in old_evs)
    new_meta, new_evs = _truth(sample_logs / f"{name}.mcap")
    assert positions_in_m(new_meta)
    by_t = {(e.start_ns, e.metadata["type"]): e for e in new_evs}
    for e in old_evs:
        si = event_si(e.metadata, old_meta)
        cur = by_t[(e.start_ns, e.metadata["type"])].metadata
        assert list(si) == list(cur) and "depth_mm" not in si
        for k, v in si.items():
            p, q = parse_position(si.get(k, "")), parse_position(cur.get(k, ""))
            if k == "depth_m":
                assert float(v) == pytest.approx(float(cur[k]), abs=RES_M * 1.01)
            elif p is not None:
                assert q is not None and np.abs(p - q).max() <= RES_M * 1.01, k
            else:
                assert v == cur[k], k


def test_truth_outcome_of_an_older_log_is_in_m() -> None:
    """The campaign's ground truth of the older F3 cut: the collision at the 0.01 mm grid in m."""
    out = truth_outcome(OLD["F3_jump"])
    (ev,) = out["events"]
    assert ev["type"] == "collision_table" and "depth_mm" not in ev
    assert ev["depth_m"] == "0.03023" and ev["where"] == "-0.13521,-0.04897,-0.03664"
    assert out["failure"] and out["type"] == "collision_table"


def test_review_prints_older_and_new_positions_in_m(tmp_path: Path, sample_logs: Path) -> None:
    """The review's truth event log says m, whichever unit the log stored."""
    from rerun.chunk import RrdReader

    from viewers.review import export_review

    texts = {}
    for tag, src in (("old", OLD["F3_jump"]), ("new", sample_logs / "F3_jump.mcap")):
        out = tmp_path / f"{tag}.rrd"
        export_review(src, out, video=False, joints=False)
        texts[tag] = [x[0] for c in RrdReader(str(out)).stream() if c.entity_path == "/events/truth"
                      and "time" in c.timeline_names for x in c.to_record_batch().column("TextLog:text").to_pylist()]
    (old,) = texts["old"]
    assert "where=-0.13521,-0.04897,-0.03664 m" in old and "depth_m=0.03023 m" in old

    def event(text: str) -> str:  # without the times: s from each log's own start
        return text.split("truth: ", 1)[1].split(" (until")[0]

    assert event(old) in [event(t) for t in texts["new"]]  # the regenerated log's collision reads the same
