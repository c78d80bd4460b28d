"""Leave-one-subject-out evaluation of the segmenters.

    python -m ctxlog.analysis.loso LOGS... [--methods hmm,paper] [--grasper-gate | --exclude grasper] [--normalize log]
        [--emission boosted] [--relative] [--workers N] [--json]
    python -m ctxlog.analysis.loso LOGS... --nested "normalize=none,log;emission_weight=0.2,0.4,0.8"

For every subject, each method is fitted on the other subjects' labelled logs and scored on the
held-out subject's logs (segment overlap = the study's "Jaccard", frame accuracy, mean IoU),
for the offline and (where defined) the causal decoder. Prints one line per method and the
mean over logs.

``--nested GRID`` chooses the hmm's hyper-parameters per held-out subject by an inner
leave-one-subject-out over the other subjects only (the best mean causal overlap on the grid),
so no figure is tuned on the subject it scores; every log's row names the parameters it got.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .features import Track, labels_of, load_track, with_jaw_joints
from .labelcheck import shared_boundaries
from .segment import (
    FEATURE_NORMALIZE,
    NORMALIZE,
    Segmenter,
    make_segmenter,
    scores,
    transition_errors_s,
)
from .threads import map_threads, resolve_workers


def loso(tracks: Sequence[Track], method: str, params: dict[str, Any] | None = None,
         causal: bool = True, folds: Sequence[str] | None = None, workers: int | None = None) -> dict[str, Any]:
    """Leave-one-subject-out scores of ``method`` over labelled ``tracks`` (every subject held out
    in turn, or only those of ``folds``); ``workers`` folds at a time, on threads (None: one per
    CPU; the same scores, :mod:`ctxlog.analysis.threads`)."""
    subjects = sorted({t.subject for t in tracks}) if folds is None else list(folds)
    t0 = time.perf_counter()

    def fit(s: str) -> Segmenter:
        train = [t for t in tracks if t.subject != s]
        return make_segmenter(method, **(params or {})).fit(train, labels_of(train))

    # the folds are fitted side by side; the held-out logs are decoded here, one at a time
    # (the paper baseline's decoding silences a warning, and warning filters are per process)
    per_log: list[dict[str, Any]] = []
    for s, seg in zip(subjects, map_threads(fit, subjects, workers), strict=True):
        test = [t for t in tracks if t.subject == s]
        for t, y in zip(test, labels_of(test), strict=True):
            pred = seg.predict(t)
            row: dict[str, Any] = {"log": Path(t.path).name, "subject": s, **scores(pred, y)}
            te = transition_errors_s(pred, y, t.t_ns)
            row["transition_error_s"] = float(np.median(te)) if te else float("nan")
            if causal and seg.causal_supported:
                pc = seg.predict_causal(t)
                row.update({f"causal_{k}": v for k, v in scores(pc, y).items()})
            per_log.append(row)
    keys = [k for k in per_log[0] if k not in ("log", "subject")]
    mean = {k: float(np.nanmean([r[k] for r in per_log if k in r])) for k in keys}
    return {"method": method, "subjects": subjects, "mean": mean, "logs": per_log,
            "seconds": time.perf_counter() - t0}


def parse_grid(text: str) -> list[dict[str, Any]]:
    """``"normalize=none,log;emission_weight=0.2,0.4"`` -> every combination, as keyword dicts."""
    axes: list[tuple[str, list[Any]]] = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, sep, values = part.partition("=")
        if not sep or not values:
            raise ValueError(f"grid part {part!r}: expected name=value,value,...")
        vals: list[Any] = []
        for v in values.split(","):
            try:
                vals.append(float(v))
            except ValueError:
                vals.append(v.strip())
        axes.append((name.strip(), vals))
    return [dict(zip([n for n, _ in axes], combo, strict=True)) for combo in itertools.product(*[v for _, v in axes])]


def choose_params(tracks: Sequence[Track], method: str, grid: Sequence[dict[str, Any]],
                  base: dict[str, Any] | None = None, metric: str = "causal_overlap", workers: int | None = None
                  ) -> tuple[dict[str, Any], list[float]]:
    """The entry of ``grid`` whose leave-one-subject-out mean ``metric`` over ``tracks`` is best
    (ties: the earlier entry), and every entry's score. Needs >= 2 subjects; the held-out scores
    of a choice made this way are those of :func:`nested_loso`."""
    if len({t.subject for t in tracks}) < 2:
        raise ValueError("choosing parameters by leave one subject out needs >= 2 subjects")
    if not grid:
        raise ValueError("choose_params: empty grid")
    got = [float(loso(tracks, method, {**(base or {}), **g}, workers=workers)["mean"].get(metric, float("nan")))
           for g in grid]
    i = max(range(len(grid)), key=lambda k: (np.nan_to_num(got[k], nan=-1.0), -k))
    return dict(grid[i]), got


def choose_normalize(tracks: Sequence[Track], base: dict[str, Any], method: str = "hmm",
                     workers: int | None = None) -> tuple[str, dict[str, float]]:
    """The ``hmm`` feature normalization (:data:`~ctxlog.analysis.segment.FEATURE_NORMALIZE`: none,
    log or both; the ensemble of the three is an option of its own, not chosen here) with the best mean causal
    overlap when each subject of ``tracks`` is held out in turn, and each value's score: the
    inner folds of ``--nested normalize=none,log,both``, so a model chosen this way scores on new
    subjects what :func:`nested_loso` prints. ``ctxlog learn --segment-normalize auto`` and the
    error evaluation's per-fold choice call this; ``base`` holds the other segmenter parameters."""
    grid = [{"normalize": v} for v in FEATURE_NORMALIZE]
    best, got = choose_params(tracks, method, grid, {k: v for k, v in base.items() if k != "normalize"}, workers=workers)
    return best["normalize"], dict(zip(FEATURE_NORMALIZE, got, strict=True))


def nested_loso(tracks: Sequence[Track], method: str, grid: Sequence[dict[str, Any]],
                base: dict[str, Any] | None = None, metric: str = "causal_overlap",
                workers: int | None = None) -> dict[str, Any]:
    """Leave-one-subject-out scores of ``method`` with its parameters chosen per held-out subject
    from ``grid`` by an inner leave-one-subject-out on the other subjects (best mean ``metric``;
    ``workers``: the inner folds fitted at a time, see :func:`loso`)."""
    subjects = sorted({t.subject for t in tracks})
    if len(subjects) < 3:
        raise ValueError(f"nested leave one subject out needs >= 3 subjects, got {len(subjects)}")
    per_log: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for s in subjects:
        train = [t for t in tracks if t.subject != s]
        test = [t for t in tracks if t.subject == s]
        best, _ = choose_params(train, method, grid, base, metric, workers)
        res = loso([*train, *test], method, {**(base or {}), **best}, folds=[s])
        for row in res["logs"]:
            row["params"] = best
            per_log.append(row)
    keys = [k for k in per_log[0] if k not in ("log", "subject", "params")]
    mean = {k: float(np.nanmean([r[k] for r in per_log if k in r])) for k in keys}
    return {"method": method, "nested": True, "grid": list(grid), "subjects": subjects, "mean": mean,
            "logs": per_log, "seconds": time.perf_counter() - t0}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ctxlog.analysis.loso", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", type=Path, help="labelled canonical logs (.mcap)")
    ap.add_argument("--methods", default="hmm,paper", help="comma-separated segmentation methods")
    ap.add_argument("--exclude", default="", help="signals the hmm segmenter ignores, e.g. grasper "
                    "(jaw joints that mirror the grasper are dropped with it, as `ctxlog learn` does)")
    ap.add_argument("--grasper-gate", action="store_true",
                    help="hmm: read the grasper only where it is plausible for the grasper-free context "
                         "(the monitor's segmenter, as `ctxlog learn` fits it)")
    ap.add_argument("--normalize", default="none", choices=NORMALIZE,
                    help="hmm feature normalization (see HSMMSegmenter: log = per-log running mean and sd, "
                         "both = the raw and the standardized features side by side, ensemble = the "
                         "none, log and both segmenters' emissions averaged)")
    ap.add_argument("--emission", default="gaussian", choices=("gaussian", "boosted"),
                    help="hmm emissions: LDA-Gaussian, or boosted trees on the features and their recent "
                         "changes (see HSMMSegmenter)")
    ap.add_argument("--relative", action="store_true",
                    help="hmm: add each arm's position from where it started and the vector between the tool "
                         "tips to the features (the monitor's segmenter, as `ctxlog learn` fits it)")
    ap.add_argument("--emission-weight", type=float, default=None,
                    help="hmm emission exponent (default: the segmenter's, 0.4; --nested may choose it)")
    ap.add_argument("--paper-max-iter", type=int, default=None, help="variational EM iterations of paper")
    ap.add_argument("--nested", default="", metavar="GRID",
                    help='choose the hmm parameters per held-out subject by inner leave one subject out '
                         'over GRID, e.g. "normalize=none,log;emission_weight=0.2,0.4,0.8"')
    ap.add_argument("--json", action="store_true", help="print the full result as JSON")
    ap.add_argument("--workers", "-j", type=int, default=0,
                    help="folds fitted at a time, on threads (default 0: one per CPU; the scores are the same)")
    a = ap.parse_args(argv)
    try:
        resolve_workers(a.workers)
    except ValueError as err:
        ap.error(f"--workers: {err}")
    tracks = [load_track(p) for p in a.logs]
    tracks = [t for t in tracks if t.labels is not None]
    for c in shared_boundaries(tracks):
        print(f"warning: {c.message()}", file=sys.stderr)
    excl = with_jaw_joints([x for x in a.exclude.split(",") if x], tracks)
    hmm: dict[str, object] = {"exclude": excl, "normalize": a.normalize, "grasper_gate": a.grasper_gate,
                              "emission": a.emission, "relative": a.relative}
    if a.emission_weight is not None:
        hmm["emission_weight"] = a.emission_weight
    params = {"hmm": hmm,
              "paper": {"max_iter": a.paper_max_iter} if a.paper_max_iter else {}}
    grid = parse_grid(a.nested) if a.nested else None
    out = [nested_loso(tracks, m, grid, params.get(m), workers=a.workers) if grid and m == "hmm"
           else loso(tracks, m, params.get(m), workers=a.workers) for m in a.methods.split(",")]
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        for r in out:
            m = r["mean"]
            print(f"{r['method']:6s} overlap {m['overlap']:.3f}  accuracy {m['accuracy']:.3f}  "
                  f"IoU {m['iou']:.3f}  transition error median {m['transition_error_s']:.2f} s"
                  + (f"  | causal overlap {m['causal_overlap']:.3f} accuracy {m['causal_accuracy']:.3f}"
                     if "causal_overlap" in m else "")
                  + f"  ({len(r['logs'])} logs, {len(r['subjects'])} folds, {r['seconds']:.1f} s)")
            worst = min(r["logs"], key=lambda x: x["overlap"])
            print(f"       worst log {worst['log']}: overlap {worst['overlap']:.3f}", flush=True)
            if r.get("nested"):
                for row in r["logs"]:
                    print(f"       {row['log']:28s} subject {row['subject']:4s} overlap {row['overlap']:.3f}"
                          f"  causal {row.get('causal_overlap', float('nan')):.3f}  params {row['params']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
