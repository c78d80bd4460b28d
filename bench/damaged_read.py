"""Benchmark: what the damage checks cost (issue 14).

Measured in the same run on the same file (a 1 kHz kinematics log plus a camera channel):
  * ``LogReader.kinematics`` (every chunk CRC-checked, message indexes checked against the
    records) against the same read of a copy whose chunks carry CRC 0 ("not computed", so no
    CRC is computed): the ratio is what the CRC check costs on the hot path;
  * ``inspect_log`` with ``verify=True`` (every chunk decompressed and CRC-checked, what
    ``ctxlog info`` does by default) against ``verify=False`` (summary and indexes only).
Usage: python bench/damaged_read.py [--minutes M]
"""

from __future__ import annotations

import argparse
import struct
import tempfile
from pathlib import Path

from read_kinematics import best  # a sibling script (bench/ is on sys.path)
from read_kinematics import build as build_kinematics_log

from ctxlog.log import LogReader, Topic, inspect_log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=3.0, help="log length at 1 kHz (default 3)")
    args = ap.parse_args()
    n = int(args.minutes * 60_000)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        build_kinematics_log(path, n, frames=True)  # the read benchmark's log plus a ~30 fps camera

        nocrc = Path(d) / "nocrc.mcap"
        buf = bytearray(path.read_bytes())
        with LogReader(path) as r:
            cis = list(r.summary.chunk_indexes)
        for ci in cis:  # the chunk's uncompressed_crc field: 0 = not computed
            struct.pack_into("<I", buf, ci.chunk_start_offset + 9 + 24, 0)
        nocrc.write_bytes(bytes(buf))

        def read(p: Path) -> None:
            with LogReader(p) as r:
                assert len(r.kinematics(Topic.KIN_LEFT)) == n

        checked = best(lambda: read(path), 5)
        unchecked = best(lambda: read(nocrc), 5)
        verified = best(lambda: inspect_log(path, verify=True), 3)
        indexes_only = best(lambda: inspect_log(path, verify=False), 3)
        size = path.stat().st_size
    print(f"log: {n} kinematic samples at 1 kHz + ~30 fps video, {len(cis)} chunks, {size / 1e6:.1f} MB")
    print(f"LogReader.kinematics, CRC-checked  : {checked * 1e3:8.1f} ms")
    print(f"LogReader.kinematics, CRC 0 copy   : {unchecked * 1e3:8.1f} ms  (baseline, same run)")
    print(f"ratio checked / unchecked          = {checked / unchecked:.2f}x")
    print(f"info (inspect_log) verify=True     : {verified * 1e3:8.1f} ms")
    print(f"info (inspect_log) verify=False    : {indexes_only * 1e3:8.1f} ms  (baseline, same run)")
    print(f"ratio verify / indexes only        = {verified / indexes_only:.2f}x")


if __name__ == "__main__":
    main()
