"""Benchmark: `ctxlog cut` (copy-through: whole chunks copied as bytes) against a naive cut.

Builds a 10-minute 1 kHz two-arm log with 30 fps 160x120 JPEG video (bench/review.py's builder),
then cuts the middle 5 minutes two ways in the same run:

- ``cut_log``: chunks wholly inside the window are copied raw, the two boundary chunks re-packed;
- naive: mcap's reader iterates every message in the window (decompressing every chunk) and
  mcap's Writer writes each one again (re-compressing), the way a cut is written without the
  copy-through rewriter.

Prints both times and the ratio naive / cut_log.

Usage: .venv/bin/python bench/cut.py [--minutes 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from review import T0, build  # the same 10-minute log as bench/review.py

from ctxlog.log.cut import CutWindow, cut_log


def naive(src: Path, dst: Path, lo: int, hi: int) -> int:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    n = 0
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        s = r.get_summary()
        w = Writer(fo, compression=CompressionType.ZSTD)
        w.start(profile=r.get_header().profile, library="naive cut")
        sid = {k: w.register_schema(v.name, v.encoding, v.data) for k, v in s.schemas.items()}
        cid = {k: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata)
               for k, c in s.channels.items()}
        for _, ch, m in r.iter_messages(starting_at=lo, ending_before=hi, log_time_order=False):
            w.add_message(cid[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
            n += 1
        for a in r.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        w.finish()
    return n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "long.mcap"
        t = time.perf_counter()
        build(log, a.minutes)
        print(f"built {a.minutes:g} min log: {log.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t:.1f} s")
        lo = T0 + int(a.minutes * 60e9 / 4)
        hi = T0 + int(a.minutes * 60e9 * 3 / 4)
        t = time.perf_counter()
        rep = cut_log(log, Path(d) / "cut.mcap", CutWindow(lo, hi, "bench: middle half"))
        dt_cut = time.perf_counter() - t
        print(f"cut_log: {dt_cut:.2f} s, {rep.messages:,} messages, {rep.chunks_copied} chunks copied as "
              f"bytes, {rep.chunks_repacked} re-packed, {rep.chunks_skipped} skipped; {rep.size_bytes / 1e6:.1f} MB")
        t = time.perf_counter()
        n = naive(log, Path(d) / "naive.mcap", lo, hi)
        dt_naive = time.perf_counter() - t
        print(f"naive (mcap reader + Writer, every message): {dt_naive:.2f} s, {n:,} messages; "
              f"{(Path(d) / 'naive.mcap').stat().st_size / 1e6:.1f} MB")
        print(f"ratio: naive / cut_log = {dt_naive / dt_cut:.1f}x")


if __name__ == "__main__":
    main()
