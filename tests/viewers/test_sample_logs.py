"""The review export on the real sample logs in sample_logs/ (skipped until they exist)."""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from ctxlog.log import Analysis, Attachment, LogReader
from viewers.review import export_review, parse_bounds

SAMPLES = sorted((Path(__file__).resolve().parents[2] / "sample_logs").glob("*.mcap"))


@pytest.mark.skipif(not SAMPLES, reason="no sample logs in sample_logs/ yet (written by the converter/annotate workers)")
@pytest.mark.parametrize("log", SAMPLES, ids=[p.name for p in SAMPLES])
def test_sample_log(log: Path, tmp_path: Path) -> None:
    s = export_review(log, tmp_path / "review.rrd")
    rd = RrdReader(str(tmp_path / "review.rrd"))
    assert len(rd.blueprints()) == 1
    rows: dict[str, int] = collections.Counter()
    series: dict[str, list] = collections.defaultdict(list)
    for c in rd.stream():
        if "time" in c.timeline_names:
            rows[c.entity_path] += c.num_rows
            if c.entity_path.endswith(("/lower", "/upper")):
                series[c.entity_path].append(c.to_record_batch())
    assert dict(rows) == s.rows
    with LogReader(log) as r:
        for topic in r.kinematics_topics():
            arm = topic.rsplit("/", 1)[-1]
            assert rows[f"/kinematics/{arm}/x"] == r.channel(topic).count
        for cam in r.camera_topics():
            assert rows[f"/camera/{cam.rsplit('/', 1)[-1]}"] == r.channel(cam).count
        atts = r.attachments()
        if Attachment.BOUNDS not in atts or not r.has(Analysis.SUBTASK):
            return
        specs, _ = parse_bounds(atts[Attachment.BOUNDS])
        spans = r.labels(Analysis.SUBTASK).spans()
        t0 = r.start_ns
    for spec in specs:
        if f"{spec.arm}/{spec.parameter}" not in s.bounds_drawn:
            continue
        for k, side in enumerate(("lower", "upper")):
            b = series[f"/kinematics/{spec.arm}/{spec.parameter}/{side}"]
            t = np.concatenate([x.column("time").cast("int64").to_numpy() for x in b])
            v = np.array([x[0] for bb in b for x in bb.column("Scalars:scalars").to_pylist()])
            for start, _, sid in spans:
                i = int(np.searchsorted(t, start - t0))
                want = spec.bounds.get(sid, (np.nan, np.nan))[k]
                assert np.allclose(v[i], want, equal_nan=True), (spec, side, sid)
