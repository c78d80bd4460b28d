"""Benchmark: `ctxlog audit` throughput at 1 and 2 workers, and the cost of a no-change re-run.

Builds an archive of COPIES copies of every MCAP log in sample_logs/ (each copy gets a
``bench.copy`` metadata record, so its bytes and content hash differ and it is really audited,
not deduplicated) plus the raw Raven CSV + video sets once, then runs the real pipeline (annotate with the model, read findings,
report) into a fresh output directory with 1 worker and with 2 workers, and finally re-runs the
2-worker audit over the unchanged archive (everything comes from the index).

Prints logs/min per worker count, the scaling ratio (2 workers vs 1, baseline = 1 worker in the
same run) and the first-run / re-run time ratio (baseline = the first 2-worker run).

Usage: .venv/bin/python bench/audit.py [--sample sample_logs] [--model M.json] [--copies 3]
       (without --model, a model is learned from the sample's fault-free logs first)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from ctxlog.audit import Audit, AuditOptions, discover
from ctxlog.log import LogReader, rewrite

REPO = Path(__file__).resolve().parents[1]


def build_archive(sample: Path, dst: Path, copies: int) -> int:
    n = 0
    for k in range(copies):
        for s in discover(sample):
            target = dst / f"copy{k}" / s.name
            target.parent.mkdir(parents=True, exist_ok=True)
            if s.format == "mcap" and s.primary.suffix == ".mcap":
                rewrite(s.primary, target,
                        add=lambda w, k=k: w.add_metadata("bench.copy", {"copy": str(k)}))
            else:  # other formats (raw Raven CSV sets): once, as they are (a byte-identical
                if k:  # copy would be deduplicated by the index, not audited)
                    continue
                for p in s.paths:
                    t = dst / f"copy{k}" / p.relative_to(sample)
                    t.parent.mkdir(parents=True, exist_ok=True)
                    (shutil.copytree if p.is_dir() else shutil.copy2)(p, t)
            n += 1
    return n


def fault_free(sample: Path) -> list[Path]:
    out = []
    for s in discover(sample):
        if s.primary.suffix != ".mcap":
            continue
        with LogReader(s.primary) as r:
            if not r.has("/truth/fault") and "fault" not in s.name.lower():
                out.append(s.primary)
    return out


def timed_audit(archive: Path, model: Path, out: Path, workers: int) -> tuple[float, int, int]:
    t0 = time.perf_counter()
    a = Audit(archive, model, out, options=AuditOptions(), workers=workers)
    plan = a.plan()
    for _ in a.execute(plan):
        pass
    s = a.finish()
    return time.perf_counter() - t0, s.processed, s.errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sample", type=Path, default=REPO / "sample_logs")
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--copies", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=2, help="runs per worker count (best kept)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the work dir here")
    args = ap.parse_args()
    if not any(args.sample.rglob("*")):
        raise SystemExit(f"{args.sample}: empty; generate the sample logs first")
    work = Path(tempfile.mkdtemp(prefix="bench_audit_")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    model = args.model
    if model is None:
        from ctxlog.analysis import learn

        model = work / "model.json"
        t = time.perf_counter()
        learn(fault_free(args.sample)).save(model, overwrite=True)
        print(f"learned {model} from the fault-free sample logs in {time.perf_counter() - t:.1f} s")
    archive = work / "archive"
    shutil.rmtree(archive, ignore_errors=True)
    n = build_archive(args.sample, archive, args.copies)
    size = sum(f.stat().st_size for f in archive.rglob("*") if f.is_file())
    print(f"archive: {n} logs ({args.copies} copies of the MCAP logs of {args.sample}, its raw "
          f"sets once), {size / 1e6:.1f} MB; "
          f"{os.cpu_count()} cores")
    print(f"load average before: {os.getloadavg()[0]:.2f} (the machine may be shared: "
          f"best of {args.repeat} interleaved runs per worker count)")
    res: dict[str, float] = {}
    best: dict[int, tuple[float, int, int]] = {}
    for _ in range(args.repeat):
        for w in (1, 2):  # interleaved, so a burst of outside load hits both
            out = work / f"out_w{w}"
            shutil.rmtree(out, ignore_errors=True)
            dt, done, errs = timed_audit(archive, model, out, w)
            print(f"  {w} worker(s): {done} logs in {dt:.1f} s")
            if w not in best or dt < best[w][0]:
                best[w] = (dt, done, errs)
    for w, (dt, done, errs) in sorted(best.items()):
        res[f"w{w}_s"] = dt
        res[f"w{w}_logs_per_min"] = done / dt * 60
        print(f"{w} worker(s), best: {done} logs in {dt:.1f} s = {done / dt * 60:.1f} logs/min "
              f"({errs} errors)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    import resource

    parent = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    res["parent_max_rss_mb"], res["worker_max_rss_mb"] = parent, child
    print(f"peak RSS: parent {parent:.0f} MB, largest worker {child:.0f} MB "
          f"(one log per worker; the parent keeps only counters)")
    res["scaling_2_vs_1"] = res["w2_logs_per_min"] / res["w1_logs_per_min"]
    print(f"scaling ratio (2 workers vs 1, baseline 1 worker): {res['scaling_2_vs_1']:.2f}x")
    dt, done, _ = timed_audit(archive, model, work / "out_w2", 2)
    res["rerun_s"] = dt
    res["first_vs_rerun"] = res["w2_s"] / dt
    print(f"no-change re-run: {dt:.2f} s ({done} logs redone) vs first run {res['w2_s']:.1f} s: "
          f"{res['first_vs_rerun']:.0f}x faster")
    import subprocess
    import sys

    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ctxlog", "-q", "audit", str(archive), "--model",
                    str(model), "--out", str(work / "out_w2"), "--json"], check=True,
                   capture_output=True)
    res["rerun_cli_s"] = time.perf_counter() - t
    print(f"no-change re-run as a command (`ctxlog audit`, interpreter start and imports "
          f"included): {res['rerun_cli_s']:.2f} s")
    print(json.dumps({k: round(v, 3) for k, v in res.items()}))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
