"""Benchmark: LogReader.kinematics (numpy arrays) vs plain mcap iteration of the same file.

Baselines measured in the same run on the same file:
  * plain iteration: `mcap.reader.make_reader(f).iter_messages(topics=[...])`, touching each
    message's bytes but decoding nothing (the issue's reference; target ratio >= 0.7);
  * iteration + protobuf decode into arrays, what a user needs to get the same numpy arrays.
Usage: python bench/read_kinematics.py [--minutes M]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from ctxlog.log import Kinematics, LogReader, LogWriter, Topic
from ctxlog.log.schemas import KinematicsPB, kinematics_from_messages


def build(path: Path, n: int, frames: bool = False) -> None:
    """A 1 kHz random-walk kinematics log of ``n`` samples; with ``frames``, a ~30 fps camera too."""
    rng = np.random.default_rng(0)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    walk = np.cumsum(rng.normal(scale=1e-5, size=(n, 3)), axis=0)
    kin = Kinematics(t_ns=t, position=walk, orientation=np.tile([0, 0, 0, 1.0], (n, 1)),
                     joint_positions=np.cumsum(rng.normal(scale=1e-4, size=(n, 8)), axis=0),
                     grasper_angle=np.full(n, 1.2), position_desired=walk)
    with LogWriter(path) as w:
        for s in range(0, n, 60_000):
            w.write_kinematics(Topic.KIN_LEFT, kin.select(slice(s, s + 60_000)))
        if frames:
            import cv2

            for k in range(0, n, 33):  # ~30 fps
                _ok, jpg = cv2.imencode(".jpg", rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
                w.add_frame("/camera/endoscope", int(t[k]), jpg.tobytes(), frame_id="endoscope")


def best(fn, repeat: int = 3) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=5.0, help="log length at 1 kHz (default 5)")
    args = ap.parse_args()
    n = int(args.minutes * 60_000)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        build(path, n)

        def ours() -> None:
            with LogReader(path) as r:
                k = r.kinematics(Topic.KIN_LEFT)
            assert len(k) == n

        def plain() -> None:
            with open(path, "rb") as f:
                c = 0
                for _, _, m in make_reader(f).iter_messages(topics=[Topic.KIN_LEFT]):
                    c += len(m.data)
            assert c > 0

        def plain_decode() -> None:
            with open(path, "rb") as f:
                msgs, ts = [], []
                for _, _, m in make_reader(f).iter_messages(topics=[Topic.KIN_LEFT]):
                    msgs.append(KinematicsPB.FromString(m.data))
                    ts.append(m.log_time)
            kinematics_from_messages(msgs, np.array(ts))

        t_ours = best(ours)
        t_plain = best(plain)
        t_dec = best(plain_decode, repeat=1)
    print(f"log: {n} samples ({args.minutes:g} min at 1 kHz), {path.name}")
    print(f"LogReader.kinematics     : {n / t_ours:12,.0f} samples/s  ({t_ours:.3f} s)")
    print(f"plain mcap iteration     : {n / t_plain:12,.0f} samples/s  ({t_plain:.3f} s)")
    print(f"iteration + protobuf dec.: {n / t_dec:12,.0f} samples/s  ({t_dec:.3f} s)")
    print(f"ratio LogReader / plain iteration     = {t_plain / t_ours:.1f}x (target >= 0.7)")
    print(f"ratio LogReader / iteration + decode  = {t_dec / t_ours:.1f}x")


if __name__ == "__main__":
    main()
