"""Segment confidence against segmentation quality, leave one subject out: where the numbers of
:mod:`ctxlog.analysis.confidence` come from.

    python -m ctxlog.evaluate.confidence LOGS... [--normalize log] [--exclude grasper] [--json]

For every subject, an ``hmm`` segmenter is fitted on the other subjects' labelled logs (the
monitor's segmenter: without the grasper and the jaw joints that mirror it, as ``ctxlog learn``
does by default) and run on the held-out subject's logs. Per log it prints the segment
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
from ..analysis.features import Track, grasper_joints, load_track
from ..analysis.segment import HSMMSegmenter, segment_overlap


def confidence_loso(tracks: Sequence[Track], *, exclude: Sequence[str] = ("grasper",), normalize: str = "none",
                    grasper_gate: bool = False,
                    threshold: float = LOW_CONFIDENCE, max_low_fraction: float = MAX_LOW_FRACTION
                    ) -> list[dict[str, Any]]:
    """One row per labelled log: overlaps, confidence statistics and the reliability verdict of
    the segmenter fitted without the log's subject."""
    tracks = [t for t in tracks if t.labels is not None]
    excl = list(exclude)
    if "grasper" in excl:
        excl += [f"joint:{j}" for j in grasper_joints(list(tracks))]
    rows = []
    for s in sorted({t.subject for t in tracks}):
        train = [t for t in tracks if t.subject != s]
        seg = HSMMSegmenter(exclude=excl, normalize=normalize, grasper_gate=grasper_gate).fit(train, [t.labels for t in train])
        for t in (t for t in tracks if t.subject == s):
            ids, conf = decode_with_confidence(seg, t)
            assert conf is not None  # an HSMMSegmenter has posteriors
            rel = context_reliability(t.t_ns, conf, threshold=threshold, max_low_fraction=max_low_fraction)
            rows.append({"log": Path(t.path).stem, "subject": s, "task": t.meta.get("task", ""),
                         "overlap": segment_overlap(ids["offline"], t.labels),
                         "causal_overlap": segment_overlap(ids["causal"], t.labels),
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
    ap.add_argument("--normalize", default="none", choices=("none", "log"), help="hmm feature normalization")
    ap.add_argument("--exclude", default="grasper", help="signals the segmenter ignores ('' = none)")
    ap.add_argument("--grasper-gate", action="store_true", help="read the grasper through the grasper gate "
                    "(with --exclude '')")
    ap.add_argument("--threshold", type=float, default=LOW_CONFIDENCE, help="low segment confidence (unit 1)")
    ap.add_argument("--max-low-fraction", type=float, default=MAX_LOW_FRACTION,
                    help="largest fraction of a reliable log in low-confidence segments")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = confidence_loso([load_track(p) for p in a.logs], exclude=[x for x in a.exclude.split(",") if x],
                           normalize=a.normalize, grasper_gate=a.grasper_gate, threshold=a.threshold,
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
