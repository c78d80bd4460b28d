"""Segment confidence against segmentation quality, leave one subject out: where the numbers of
:mod:`ctxlog.analysis.confidence` come from.

    python -m ctxlog.evaluate.confidence LOGS... [--exclude grasper] [--no-grasper-gate] [--emission gaussian] [--json]

For every subject, an ``hmm`` segmenter is fitted on the other subjects' labelled logs (by
default the monitor's segmenter, :data:`~ctxlog.analysis.segment.MONITOR_PARAMS`, as ``ctxlog
learn`` fits it; ``--exclude grasper --no-grasper-gate --emission gaussian --no-relative`` gives
the grasper-free Gaussian segmenter the thresholds were first chosen on) and run on the held-out
subject's logs. Per log it prints the segment
overlap of both decodings, the mean confidence, the fraction of the log in low-confidence segments (below
``--threshold``), the longest such stretch, and the verdict at ``--max-low-fraction``. The
thresholds are not fitted here: they are the module's constants, chosen on the simulated sample
logs (largest low fraction seen) and checked on real trials the segmenter is known to get wrong.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.confidence import (
    LOW_CONFIDENCE,
    MAX_LOW_FRACTION,
    context_reliability,
    decode_with_confidence,
)
from ..analysis.features import Track, labels_of, load_track, with_jaw_joints
from ..analysis.segment import MONITOR_PARAMS, NORMALIZE, HSMMSegmenter, segment_overlap


def confidence_loso(tracks: Sequence[Track], *, params: dict[str, Any] | None = None,
                    threshold: float = LOW_CONFIDENCE, max_low_fraction: float = MAX_LOW_FRACTION
                    ) -> list[dict[str, Any]]:
    """One row per labelled log: overlaps, confidence statistics and the reliability verdict of
    the ``hmm`` segmenter with ``params`` (default :data:`MONITOR_PARAMS`) fitted without the
    log's subject. ``"grasper"`` in ``params["exclude"]`` drops the jaw joints that mirror it too."""
    tracks = [t for t in tracks if t.labels is not None]
    params = dict(MONITOR_PARAMS if params is None else params)
    params["exclude"] = with_jaw_joints(params.get("exclude"), tracks)
    rows = []
    for s in sorted({t.subject for t in tracks}):
        train = [t for t in tracks if t.subject != s]
        seg = HSMMSegmenter(**params).fit(train, labels_of(train))
        test = [t for t in tracks if t.subject == s]
        for t, y in zip(test, labels_of(test), strict=True):
            ids, conf = decode_with_confidence(seg, t)
            assert conf is not None  # an HSMMSegmenter has posteriors
            rel = context_reliability(t.t_ns, conf, threshold=threshold, max_low_fraction=max_low_fraction)
            rows.append({"log": Path(t.path).stem, "subject": s, "task": t.meta.get("task", ""),
                         "overlap": segment_overlap(ids["offline"], y),
                         "causal_overlap": segment_overlap(ids["causal"], y),
                         **{f"{k}_{p}": v for k, d in (("low_fraction", rel.low_fraction),
                                                       ("longest_low_s", rel.longest_low_s),
                                                       ("mean_confidence", rel.mean_confidence))
                            for p, v in d.items()},
                         "reliable": rel.reliable})
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ctxlog.evaluate.confidence", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", type=Path, help="labelled canonical logs (.mcap) of one task")
    ap.add_argument("--normalize", default="none", choices=NORMALIZE, help="hmm feature normalization")
    ap.add_argument("--exclude", default="", help="signals the segmenter ignores, e.g. grasper (also switches "
                    "the grasper gate off)")
    ap.add_argument("--no-grasper-gate", action="store_true", help="read the grasper everywhere, not through "
                    "the grasper gate")
    ap.add_argument("--emission", default=MONITOR_PARAMS["emission"], choices=("gaussian", "boosted"),
                    help="hmm emissions (default: the monitor's)")
    ap.add_argument("--no-relative", action="store_true", help="without the relative position features")
    ap.add_argument("--threshold", type=float, default=LOW_CONFIDENCE, help="low segment confidence (unit 1)")
    ap.add_argument("--max-low-fraction", type=float, default=MAX_LOW_FRACTION,
                    help="largest fraction of a reliable log in low-confidence segments")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    excl = [x for x in a.exclude.split(",") if x]
    params = {**MONITOR_PARAMS, "exclude": excl, "normalize": a.normalize, "emission": a.emission,
              "grasper_gate": not a.no_grasper_gate and "grasper" not in excl, "relative": not a.no_relative}
    if a.emission != MONITOR_PARAMS["emission"]:
        params.pop("emission_weight")  # the monitor's weight is the boosted emissions'; gaussian keeps its default
    rows = confidence_loso([load_track(p) for p in a.logs], params=params, threshold=a.threshold,
                           max_low_fraction=a.max_low_fraction)
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'log':26s} overlap causal | mean conf | low fraction off/causal | longest low s | verdict")
    for r in rows:
        print(f"{r['log']:26s} {r['overlap']:.3f}   {r['causal_overlap']:.3f} | {r['mean_confidence_offline']:.3f}"
              f"     | {r['low_fraction_offline']:.3f} / {r['low_fraction_causal']:.3f}           | "
              f"{r['longest_low_s_offline']:6.2f}        | {'reliable' if r['reliable'] else 'UNRELIABLE'}")
    bad = [r for r in rows if not r["reliable"]]
    good = [r for r in rows if r["reliable"]]
    lf = [r["low_fraction_offline"] for r in rows]
    print(f"{len(rows)} logs, {len(bad)} unreliable; low fraction (offline) max {max(lf):.3f}; mean overlap "
          f"reliable {np.mean([r['overlap'] for r in good]) if good else float('nan'):.3f}, unreliable "
          f"{np.mean([r['overlap'] for r in bad]) if bad else float('nan'):.3f} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
