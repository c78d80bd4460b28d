"""Benchmark: reading a model file (``load_model``) against parsing its JSON alone.

In the same run, on a model file (default: the test fixture, format 1, written by ``ctxlog learn``
at 1ec0e16; or ``--model PATH``) and the same model saved by this ctxlog (the format it writes):

- floor: ``json.loads`` of the file's text (no model can be read faster than it is parsed);
- ``load_model``: parse + schema check (:func:`~ctxlog.analysis.modelschema.validate_model`) +
  building the estimators (format 1: migrated to the learned arrays);
- the two steps apart, and the model's sha256 (its compact JSON encoded, no cache).

Prints each as milliseconds (the best of ``--repeat`` runs) and as a ratio to the floor.

Usage: .venv/bin/python bench/model_load.py [--model PATH] [--repeat 30]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ctxlog.analysis.model import ContextModel, load_model
from ctxlog.analysis.modelschema import validate_model

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "analysis" / "data" / "model_format1.json"


def best_ms(fn: Callable[[], Any], repeat: int) -> float:
    out = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", type=Path, default=FIXTURE, help="a model file (any format this ctxlog reads)")
    ap.add_argument("--repeat", type=int, default=30)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        saved = load_model(a.model).save(Path(d) / "saved.json")  # the format this ctxlog writes
        files = {f"format {json.loads(p.read_text())['format']}{' (saved)' if p == saved else ''}": p
                 for p in (a.model, saved)}
        print(f"model {a.model.name}, best of {a.repeat}")
        for name, p in files.items():
            text = p.read_text()
            doc = json.loads(text)
            model = load_model(p)
            floor = best_ms(lambda text=text: json.loads(text), a.repeat)
            rows = {"load_model": best_ms(lambda p=p: load_model(p), a.repeat),
                    "  schema check": best_ms(lambda doc=doc: validate_model(doc), a.repeat),
                    "  estimators from JSON": best_ms(lambda doc=doc: ContextModel.from_json(doc), a.repeat),
                    "sha256 (compact JSON)": best_ms(lambda m=model: m.sha256, a.repeat)}
            print(f"{name} ({len(text) / 1e3:.0f} kB): json.loads {floor:.2f} ms (floor)")
            for k, v in rows.items():
                print(f"  {k:<24} {v:7.2f} ms  {v / floor:5.2f} x the floor")


if __name__ == "__main__":
    main()
