"""The review of a log annotated at 9282dbf, whose events name their decoding ``path``: each
violation and time to react is shown on its own decoding, as that code showed it."""

from __future__ import annotations

import collections
from pathlib import Path

from rerun.chunk import RrdReader

from tests.before_decoding import LOG, LOG_SEEN
from viewers.review import export_review


def test_review_of_a_log_annotated_before_the_rename(tmp_path: Path) -> None:
    s = export_review(LOG, tmp_path / "r.rrd")
    chunks: dict[str, list] = collections.defaultdict(list)
    for c in RrdReader(str(tmp_path / "r.rrd")).stream():
        if "time" in c.timeline_names:
            chunks[c.entity_path].append(c)

    def states(entity: str) -> set[str]:  # every label a lane shows (overlapping spans are joined by "; ")
        return {label for c in chunks[entity] for x in c.to_record_batch().column("StateChange:state").to_pylist()
                if x and x[0] for label in x[0].split("; ")}

    assert "/monitor/violation/offline" in chunks and "/monitor/violation/causal" in chunks
    assert states("/lanes/6_violations") == {"right grasper upper (offline)", "right grasper upper (causal)"}
    ttr = sorted(LOG_SEEN["read_annotation"]["time_to_react"], key=lambda t: t["seconds"])
    assert states("/lanes/7_time_to_react") == {f"time to react {t['seconds']:.2f} s ({t['path']})" for t in ttr}
    assert s.violations == 2 and sorted(s.time_to_react_s) == [t["seconds"] for t in ttr]
