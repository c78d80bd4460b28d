"""Benchmark: Raven `rostopic echo -p` CSV -> canonical MCAP, against this machine's floor for it.

Generates a realistic 1 kHz raven_state CSV in a temp dir (default 120 s, the columns the
simulator and ContextMonitor exports carry: %time, hdr, runlevel, sublevel, pos, ori, pos_d,
jpos, grasp_d, seg_label; ``--full`` adds every other raven_state array column), then times in
the same run, interleaved (one call of each per round, so drifting load hits both alike):

* the floor: pyarrow.csv's parse of the same CSV alone (the converter's own streaming read:
  the same block size, column types and columns, iterated to the end; nothing converted or
  written);
* the output's compression: zstd (the writer's level) and CRC-32 of every compressed chunk
  payload of the converter's own output, the same bytes (one thread), which no conversion to
  this format avoids; "floor 2" is the parse plus this compression, in the same round;
* the source's sha256 (the provenance record's, also unavoidable; printed, in no floor);
* ctxlog: ``converters.convert`` (Arrow block parser, numpy transforms, bulk chunk writer, the
  output fsynced);

and, once, a naive converter: pandas.read_csv (csv module if pandas is missing) + one protobuf
message built, serialized and written with the mcap writer per row and arm.

Prints best-of-N and median wall time, CPU time (time.process_time, all threads), rows/s, the
converter's fraction of the parse-only rate (issue #15's floor; target >= 0.6) and of floor 2,
each by wall time (best, median) and per CPU second, the most any converter writing this
output could reach against that floor (the parse and the compression CPU spread perfectly over the
cores, nothing else), and the speed-up over the naive one; and
the converter's CPU by thread (median over its runs; time.thread_time of each thread it starts,
so the parse and compression threads can be set against the floors measured alone).
``--what-if`` adds the converter writing zstd level 1, lz4 or uncompressed chunks instead
(not what it ships), each against the parse in the same rounds, to show what the format costs.
Usage: python bench/convert_raven.py [--seconds 120] [--full] [--repeat 5] [--what-if]
"""

from __future__ import annotations

import argparse
import inspect
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

T0 = 1_700_000_000_000_000_000
FULL_EXTRA = {"type": 2, "ori_d": 18, "encVals": 16, "dac_val": 16, "tau": 16, "mpos": 16,
              "mvel": 16, "mvel_d": 16, "jvel": 16, "mpos_d": 16, "jpos_d": 16, "encoffsets": 16,
              "current_cmd": 16, "sim_mpos": 3, "sim_mvel": 3, "sim_jpos": 3}


def generate(path: Path, seconds: float, full: bool) -> int:
    n = int(seconds * 1000)
    rng = np.random.default_rng(1)
    k = np.arange(n)
    stamp = T0 + k * 1_000_000
    recv = stamp + rng.integers(80_000, 600_000, n)
    cols = ["%time", "field.hdr.seq", "field.hdr.stamp", "field.hdr.frame_id", "field.runlevel",
            "field.sublevel"]
    data: list[np.ndarray] = [recv, k, stamp]
    fmt = ["%d", "%d", "%d", "/0_link", "%d", "%d"]
    data += [np.where(k < 50, 1, 3), np.zeros(n, np.int64)]
    pos = (np.column_stack([np.sin(k / 900 + i) for i in range(6)]) * 60_000).astype(np.int64)
    a = k / 3000
    c, s = np.cos(a), np.sin(a)
    R = np.column_stack([c, -s, 0 * a, s, c, 0 * a, 0 * a, 0 * a, 1 + 0 * a])
    groups = [("pos", pos, "%d"), ("ori", np.hstack([R, R]), "%.6f"),
              ("pos_d", pos + rng.integers(-20, 20, (n, 6)), "%d"),
              ("jpos", np.column_stack([30 * np.sin(k / 700 + i) for i in range(16)]), "%.4f"),
              ("grasp_d", np.column_stack([np.full(n, 1.57), 1.0 + 0.5 * np.sin(k / 2000)]), "%.5f")]
    if full:
        groups += [(g, rng.normal(size=(n, w)) * 10, "%.4f") for g, w in FULL_EXTRA.items()]
    for name, arr, f in groups:
        cols += [f"field.{name}{i}" for i in range(arr.shape[1])]
        data += list(arr.T)
        fmt += [f] * arr.shape[1]
    cols.append("field.seg_label")
    data.append(np.minimum(k * 7 // n, 6))
    fmt.append("%d")
    line = ",".join(fmt) + "\n"
    rows = np.empty((n, len(data)), object)
    for j, col in enumerate(data):
        rows[:, j] = col.tolist()
    with open(path, "w") as fh:
        fh.write(",".join(cols) + "\n")
        fh.writelines(line % tuple(r) for r in rows.tolist())
    return n


def _rows(src: Path):
    with open(src) as f:
        next(f)
        yield from f


def parse_only(src: Path) -> None:
    """pyarrow.csv's parse of the CSV alone, as the converter calls it (streaming, typed columns,
    the used columns only), iterated to the end: the floor of a conversion on this machine."""
    from converters.raven import _arrow_read, layout, read_header

    lay = layout(src, read_header(src))
    for _ in _arrow_read(src, lay, 1 << 20, [], []):
        pass


def chunk_payloads(mcap_path: Path) -> list[bytes]:
    """The uncompressed payload of every zstd chunk of ``mcap_path`` (what its writer compressed)."""
    from mcap.reader import make_reader

    from ctxlog.log.mcapio import read_chunk

    size = mcap_path.stat().st_size
    with open(mcap_path, "rb") as f:
        cis = make_reader(f).get_summary().chunk_indexes
        return [read_chunk(f, ci, size)[0] for ci in cis if ci.compression == "zstd"]


def compress_only(payloads: list[bytes], level: int) -> int:
    """zstd at ``level`` + CRC-32 of each payload, as LogWriter does per chunk (one thread);
    returns the compressed bytes."""
    import zlib

    import zstandard

    z = zstandard.ZstdCompressor(level=level)
    n = 0
    for p in payloads:
        n += len(z.compress(p))
        zlib.crc32(p)
    return n


def naive(src: Path, dst: Path) -> int:
    """Read the whole CSV, then one protobuf message per row and arm through mcap's Writer."""
    from mcap.writer import Writer

    from ctxlog.log.schemas import KinematicsPB, file_descriptor_set_bytes

    try:
        import pandas as pd

        df = pd.read_csv(src)
        cols = {c: df[c].to_numpy() for c in df.columns}
        n = len(df)
    except ImportError:  # csv module fallback
        import csv

        with open(src, newline="") as f:
            rd = csv.reader(f)
            head = next(rd)
            rows = list(rd)
        cols = {h: np.array([r[i] for r in rows]) for i, h in enumerate(head)}
        n = len(rows)
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="ctxlog", library="naive")
        sid = w.register_schema("ctxlog.Kinematics", "protobuf", file_descriptor_set_bytes())
        chans = {arm: w.register_channel(f"/kinematics/{arm}", "protobuf", sid) for arm in ("left", "right")}
        for i in range(n):
            if int(cols["field.runlevel"][i]) not in (2, 3):
                continue
            t = int(cols["field.hdr.stamp"][i])
            for a, arm in enumerate(("left", "right")):
                m = KinematicsPB(timestamp_ns=t)
                m.position.x = float(cols[f"field.pos{3 * a}"][i]) * 1e-6
                m.position.y = float(cols[f"field.pos{3 * a + 1}"][i]) * 1e-6
                m.position.z = float(cols[f"field.pos{3 * a + 2}"][i]) * 1e-6
                m.position_desired.x = float(cols[f"field.pos_d{3 * a}"][i]) * 1e-6
                m.position_desired.y = float(cols[f"field.pos_d{3 * a + 1}"][i]) * 1e-6
                m.position_desired.z = float(cols[f"field.pos_d{3 * a + 2}"][i]) * 1e-6
                m.joint_positions.extend(np.deg2rad(float(cols[f"field.jpos{8 * a + j}"][i]))
                                         for j in range(8))
                m.grasper_angle = float(cols[f"field.grasp_d{a}"][i])
                w.add_message(chans[arm], t, m.SerializeToString(), t)
        w.finish()
    return n


def what_if(src: Path, out: Path, repeat: int) -> None:
    """The converter with the output compressed otherwise than it ships (the LogWriter it opens
    gets other settings), each against the parse in interleaved rounds: what the output format
    costs. Prints rates relative to the parse and the output size."""
    import functools

    import converters.raven as raven
    from converters import api as converters

    shipped = raven.LogWriter
    variants = {"zstd 3 (shipped)": {}, "zstd 1": {"zstd_level": 1}, "lz4": {"compression": "lz4"},
                "none": {"compression": "none"}}
    runs: dict[str, list[tuple[float, float]]] = {k: [] for k in ["parse", *variants]}
    size: dict[str, float] = {}
    try:
        for _ in range(repeat):
            runs["parse"].append(timed(lambda: parse_only(src)))
            for name, kw in variants.items():
                raven.LogWriter = functools.partial(shipped, **kw)  # type: ignore[misc]
                runs[name].append(timed(lambda: converters.convert(src, out, force=True)))
                size[name] = out.stat().st_size / 1e6
    finally:
        raven.LogWriter = shipped  # type: ignore[misc]
    w_p, c_p = min(runs["parse"])
    print(f"what-if, output compression (not shipped), best of {repeat} interleaved with the parse "
          f"({w_p:.3f} s, {c_p:.2f} CPU s):")
    for name in variants:
        w, c = min(runs[name])
        print(f"  {name:17s} {size[name]:5.1f} MB: {w:.3f} s [{c:.2f} CPU s]; / parse-only rate "
              f"{w_p / w:.2f} best, {c_p / c:.2f} per CPU s")


# the converter's threads by name prefix (converters/raven.py, converters/common.py, ctxlog/log)
THREAD_ROLES = {"ctxlog-csv-parse": "parse thread (Arrow + to numpy)", "ctxlog-write": "write thread",
                "ctxlog-zstd": "zstd + CRC-32 pool", "ctxlog-sha256": "sha256",
                "ctxlog-fsync": "fsync, unlink", "ctxlog-free-replaced": "fsync, unlink"}


class ThreadCPU:
    """CPU seconds per thread role of the calls made inside :meth:`run`: each thread's
    ``time.thread_time`` when it ends (charged to the call that started it), the calling
    thread's own, and the rest of the process's (threads Python did not start: Arrow's and
    OpenBLAS's pools)."""

    def __init__(self) -> None:
        import threading

        self.runs: list[dict[str, float]] = []
        self._current: dict[str, float] | None = None
        self._lock = threading.Lock()
        run = threading.Thread.run
        cpu = self

        def timed_run(thread: Any) -> None:
            into = cpu._current
            try:
                run(thread)
            finally:
                if into is not None:
                    name = next((r for p, r in THREAD_ROLES.items() if thread.name.startswith(p)), "other thread")
                    with cpu._lock:
                        into[name] = into.get(name, 0.0) + time.thread_time()

        threading.Thread.run = timed_run  # type: ignore[method-assign]

    def run(self, fn: Any) -> Any:
        """``fn()``, its CPU by thread recorded as one more entry of :attr:`runs`."""
        into: dict[str, float] = {}
        self._current = into
        p, t = time.process_time(), time.thread_time()
        try:
            return fn()
        finally:
            self._current = None
            into["main thread (first block parse, numpy, finish)"] = time.thread_time() - t
            into["process"] = time.process_time() - p
            self.runs.append(into)

    def medians(self, wait: float = 0.5) -> dict[str, float]:
        """Median CPU s per role over the runs (after ``wait`` s for threads still ending);
        "untracked" = the process's CPU during the call minus the roles'."""
        time.sleep(wait)
        keys = {k for r in self.runs for k in r}
        med = {k: float(np.median([r.get(k, 0.0) for r in self.runs])) for k in keys}
        med["untracked (Arrow's, BLAS's threads)"] = float(np.median(
            [r["process"] - sum(v for k, v in r.items() if k != "process") for r in self.runs]))
        return med


def timed(fn: Any) -> tuple[float, float]:
    """(wall s, CPU s) of one call; CPU is time.process_time (all threads of this process: the
    parse, write and compression threads count too)."""
    t, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t, time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="recording length at 1 kHz")
    ap.add_argument("--full", action="store_true", help="every raven_state array column")
    ap.add_argument("--repeat", type=int, default=5, help="runs of the converter (best-of-N)")
    ap.add_argument("--what-if", action="store_true",
                    help="also time the converter writing other compressions (zstd 1, lz4, none; "
                         "not what it ships), each against the parse in the same rounds")
    args = ap.parse_args()
    # (converters.api works even if the editable install predates converters/__init__.py)
    from converters import api as converters
    from converters.common import file_info
    from ctxlog.log import LogWriter

    level = int(inspect.signature(LogWriter).parameters["zstd_level"].default)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "raven.csv"
        t = time.perf_counter()
        n = generate(src, args.seconds, args.full)
        ncol = len(src.open().readline().split(","))
        cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                    if ln.startswith("model name")), "?") if Path("/proc/cpuinfo").exists() else "?"
        print(f"generated {n} rows x {ncol} columns ({src.stat().st_size / 1e6:.1f} MB) "
              f"in {time.perf_counter() - t:.1f} s; load average {os.getloadavg()[0]:.1f} on "
              f"{os.cpu_count()} cores ({cpu})")
        reps: list[Any] = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # warm-up on a small file: imports (pyarrow, cv2, ...) are not throughput
            small = Path(d) / "small.csv"
            small.write_text("".join(src.open().readline() for _ in range(1))
                             + "".join(line for _, line in zip(range(2000), _rows(src), strict=False)))
            converters.convert(small, Path(d) / "small.mcap")
            parse_only(small)
            out = Path(d) / "ctxlog.mcap"
            converters.convert(src, out)  # untimed: the output whose chunks floor 2 compresses
            payloads = chunk_payloads(out)
            runs: dict[str, list[tuple[float, float]]] = {"parse": [], "compress": [], "sha256": [],
                                                          "ours": []}
            by_thread = ThreadCPU()
            for _ in range(args.repeat):  # interleaved rounds
                runs["parse"].append(timed(lambda: parse_only(src)))
                runs["compress"].append(timed(lambda: compress_only(payloads, level)))
                runs["sha256"].append(timed(lambda: file_info(src)))
                runs["ours"].append(timed(lambda: by_thread.run(
                    lambda: reps.append(converters.convert(src, out, force=True)))))
        rep = reps[-1]
        # floor 2 of each round: its parse + its compression (serial work, one core)
        runs["floor2"] = [(a + c, b + e) for (a, b), (c, e) in zip(runs["parse"], runs["compress"],
                                                                     strict=True)]
        best = {k: min(v) for k, v in runs.items()}
        med = {k: float(np.median([w for w, _ in v])) for k, v in runs.items()}
        (w_parse, c_parse), (w_ours, c_ours) = best["parse"], best["ours"]
        (w_comp, c_comp), (w_fl2, c_fl2) = best["compress"], best["floor2"]
        mb_in = sum(map(len, payloads)) / 1e6
        mb_out = compress_only(payloads, level) / 1e6
        print(f"floor: Arrow CSV parse alone (no conversion, no writing), best of {args.repeat}: "
              f"{n / w_parse:,.0f} rows/s [{c_parse:.2f} CPU s, {n / c_parse:,.0f} rows per CPU s] "
              f"(median {n / med['parse']:,.0f} rows/s)")
        print(f"compression of the output alone: zstd level {level} + CRC-32 of its {len(payloads)} "
              f"chunks ({mb_in:.1f} MB -> {mb_out:.1f} MB), one thread, best of {args.repeat}: "
              f"{w_comp:.3f} s [{c_comp:.2f} CPU s] (median {med['compress']:.3f} s)")
        w_sha, c_sha = best["sha256"]
        print(f"the source's sha256 alone (the provenance record needs it; in no floor), best of "
              f"{args.repeat}: {w_sha:.3f} s [{c_sha:.2f} CPU s]")
        print(f"floor 2: parse + that compression, best of {args.repeat}: {w_fl2:.3f} s, "
              f"{n / w_fl2:,.0f} rows/s [{c_fl2:.2f} CPU s] (median {n / med['floor2']:,.0f} rows/s)")
        print(f"ctxlog converter, best of {args.repeat}: {w_ours:.3f} s, {n / w_ours:,.0f} rows/s "
              f"(median {n / med['ours']:,.0f} rows/s) [{c_ours:.2f} CPU s, {n / c_ours:,.0f} rows per "
              f"CPU s] ({rep.rows['/kinematics/left']} samples/arm written, fields: position, "
              f"orientation, joints, grasper, position_desired, subtask labels)")
        med_cpu = by_thread.medians()
        order = sorted((k for k in med_cpu if k != "process"), key=lambda k: -med_cpu[k])
        print(f"converter CPU by thread, median of {args.repeat}: "
              + ", ".join(f"{k} {med_cpu[k]:.3f}" for k in order)
              + f" (process {med_cpu['process']:.3f} s); alone: parse {float(np.median([c for _, c in runs['parse']])):.3f},"
              f" compression {float(np.median([c for _, c in runs['compress']])):.3f},"
              f" sha256 {float(np.median([c for _, c in runs['sha256']])):.3f} CPU s")
        frac = w_parse / w_ours
        print(f"converter / parse-only rate: {frac:.2f} best, {med['parse'] / med['ours']:.2f} median, "
              f"{c_parse / c_ours:.2f} per CPU s; target >= 0.6: {'met' if frac >= 0.6 else 'NOT met'}")
        print(f"converter / floor 2 rate: {w_fl2 / w_ours:.2f} best, {med['floor2'] / med['ours']:.2f} "
              f"median, {c_fl2 / c_ours:.2f} per CPU s (the converter runs parse and compression on "
              f"threads side by side, so above 1 is possible with a free core)")
        print(f"parse + compression + sha256, the work every conversion to this format does: "
              f"{c_fl2 + c_sha:.2f} CPU s = {(c_fl2 + c_sha) / c_ours:.2f} of the converter's")
        # The most any converter writing this output can reach against the parse-only floor: it
        # parses (no faster than the parse alone, which is one streaming pass) and compresses
        # (the same bytes), with at best every core busy on the two and nothing else.
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        bound = w_parse / max(w_parse, (c_parse + c_comp) / cores)
        print(f"reachable at best with this output on {cores} cores (parse + compression CPU spread "
              f"perfectly, no other work): {bound:.2f} of the parse-only rate; the converter "
              f"reaches {frac / bound:.2f} of that")
        t, c = time.perf_counter(), time.process_time()
        naive(src, Path(d) / "naive.mcap")
        t_naive, c_naive = time.perf_counter() - t, time.process_time() - c
        print(f"naive baseline (pandas/csv + per-row protobuf + mcap writer, fewer fields), 1 run: "
              f"{t_naive:.2f} s, {n / t_naive:,.0f} rows/s [{c_naive:.2f} CPU s, "
              f"{n / c_naive:,.0f} rows per CPU s]")
        print(f"ratio: {t_naive / w_ours:.1f}x faster (wall, best run), {c_naive / c_ours:.1f}x less CPU; "
              f"load average now {os.getloadavg()[0]:.1f}")
        if args.what_if:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                what_if(src, out, args.repeat)


if __name__ == "__main__":
    main()
