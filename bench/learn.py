"""Benchmark: ``learn`` with its segmenters fitted side by side, against one at a time.

In the same run, alternating (one call of each per round, so drifting load hits both alike), on
the 10 fault-free sample logs (or ``--logs``):

- baseline: ``learn(logs, workers=1)``: every segmenter fitted one after the other (the final
  one, and per held-out subject the monitor's and the every-signal one of the calibration);
- ``learn(logs)``: the same fits on threads, one per CPU (:mod:`ctxlog.analysis.threads`), the
  final fit beside the calibration's.

Both models are compared (their JSON, but for the time of creation): the bench fails if they
differ. Prints wall and CPU time (``time.process_time``, all threads) of each, best and median of
``--repeat`` rounds, and the speed-up. ``--ensemble`` learns ``--segment-normalize ensemble``
(three segmenters per fit), ``--vision`` the video reference too (serial, the same in both).

Usage: .venv/bin/python bench/learn.py [--repeat 3] [--ensemble] [--vision] [--logs A.mcap B.mcap ...]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from ctxlog.analysis import learn
from ctxlog.analysis.threads import cpu_count

REPO = Path(__file__).resolve().parents[1]


def doc(path: Path) -> dict[str, Any]:
    d = json.loads(path.read_text())
    d["provenance"].pop("created_utc")
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="rounds (each learns once serially, once on threads)")
    ap.add_argument("--ensemble", action="store_true", help="the ensemble segmenter (--segment-normalize ensemble)")
    ap.add_argument("--vision", action="store_true", help="also learn the video reference (serial in both)")
    ap.add_argument("--logs", nargs="+", type=Path, default=sorted((REPO / "sample_logs").glob("S*_T*.mcap")))
    a = ap.parse_args()
    params = {"normalize": "ensemble"} if a.ensemble else None
    n = cpu_count()
    times: dict[str, list[tuple[float, float]]] = {"one at a time": [], f"{n} threads": []}
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"learn on {len(a.logs)} logs ({'ensemble' if a.ensemble else 'default'} segmenter, "
          f"vision {'on' if a.vision else 'off'}); {n} CPUs, load average {load:.2f}")
    with tempfile.TemporaryDirectory() as d:
        for r in range(a.repeat):
            for (name, runs), workers in zip(times.items(), (1, None), strict=True):
                out = Path(d) / f"{workers}.json"
                w0, c0 = time.perf_counter(), time.process_time()
                learn(a.logs, vision=a.vision, segmenter_params=params, workers=workers).save(out, overwrite=True)
                runs.append((time.perf_counter() - w0, time.process_time() - c0))
                print(f"  round {r + 1}: {name}: {runs[-1][0]:.1f} s", flush=True)
            if doc(Path(d) / "1.json") != doc(Path(d) / "None.json"):
                raise SystemExit("the models differ: fitting on threads changed the model")
    base = min(w for w, _ in times["one at a time"])
    for name, runs in times.items():
        walls = [w for w, _ in runs]
        print(f"{name:14s} best {min(walls):6.1f} s, median {statistics.median(walls):6.1f} s, "
              f"CPU {statistics.median(c for _, c in runs):6.1f} s  ({base / min(walls):.2f}x one at a time, best)")
    print(f"the models are the same (JSON but for the creation time); load average now "
          f"{os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan'):.2f}")


if __name__ == "__main__":
    main()
