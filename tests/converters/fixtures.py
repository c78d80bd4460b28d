"""Fixture writers for converter tests: Raven CSVs as `rostopic echo -p` writes them, videos
(OpenCV), frame-time CSVs, ROS bags (rosbags' own writers), COMPASS CSVs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

T0 = 1_700_000_000_000_000_000
SIM_COLUMNS = (["%time", "field.hdr.seq", "field.hdr.stamp", "field.hdr.frame_id", "field.runlevel",
                "field.sublevel"] + [f"field.pos{i}" for i in range(6)]
               + [f"field.pos_d{i}" for i in range(6)] + [f"field.ori{i}" for i in range(18)]
               + [f"field.jpos{i}" for i in range(16)] + [f"field.grasp_d{i}" for i in range(2)]
               + ["field.seg_label"])


def rot_z(a: np.ndarray) -> np.ndarray:
    """float[n, 3, 3] rotations about z by angles a (rad)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def raven_state(n: int = 2000, rate_hz: float = 1000.0, seed: int = 0) -> dict[str, np.ndarray]:
    """Synthetic raven_state samples in source units (pos um int, jpos deg, grasp rad)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    stamp = T0 + np.round(k * 1e9 / rate_hz).astype(np.int64)
    pos = (np.column_stack([np.sin(k / 300 + i) for i in range(6)]) * 50_000).astype(np.int64)
    pos_d = pos + rng.integers(-30, 30, (n, 6))
    ang = k / 1000.0
    ori = np.concatenate([rot_z(ang).reshape(n, 9), rot_z(-ang).reshape(n, 9)], axis=1)
    jpos = np.column_stack([np.linspace(-30, 30, n) + i for i in range(16)])
    grasp = np.column_stack([np.full(n, 1.57), np.where(k > n // 2, 0.11, 1.2)])
    runlevel = np.full(n, 3)
    runlevel[:10] = 1
    seg = np.minimum(k * 7 // n, 6)
    return {"stamp": stamp, "recv": stamp + 250_000, "pos": pos, "pos_d": pos_d, "ori": ori,
            "jpos": jpos, "grasp_d": grasp, "runlevel": runlevel, "seg_label": seg}


def write_raven_csv(path: Path, st: dict[str, np.ndarray], columns: list[str] | None = None,
                    frame_id: str = "/0") -> Path:
    """One row per sample, as `rostopic echo -p` prints raven_state (any subset of columns)."""
    cols = columns or SIM_COLUMNS
    n = len(st["stamp"])
    series: dict[str, list[str]] = {
        "%time": [str(v) for v in st["recv"]], "field.hdr.seq": [str(i) for i in range(n)],
        "field.hdr.stamp": [str(v) for v in st["stamp"]], "field.hdr.frame_id": [frame_id] * n,
        "field.runlevel": [str(v) for v in st["runlevel"]], "field.sublevel": ["0"] * n,
        "field.seg_label": [str(v) for v in st["seg_label"]]}
    for f, fmt in (("pos", "{:d}"), ("pos_d", "{:d}"), ("ori", "{!r}"), ("jpos", "{!r}"),
                   ("grasp_d", "{!r}")):
        a = st[f]
        for i in range(a.shape[1]):
            series[f"field.{f}{i}"] = [fmt.format(int(v) if fmt == "{:d}" else float(v)) for v in a[:, i]]
    with open(path, "w") as fh:
        fh.write(",".join(cols) + "\n")
        fh.write("\n".join(",".join(r) for r in zip(*(series[c] for c in cols), strict=True)) + "\n")
    return path


def write_video(path: Path, n_frames: int, size: tuple[int, int] = (64, 48), fps: float = 30.0) -> Path:
    import cv2

    fourcc = cv2.VideoWriter_fourcc(*("mp4v" if path.suffix == ".mp4" else "MJPG"))
    vw = cv2.VideoWriter(str(path), fourcc, fps, size)
    for i in range(n_frames):
        img = np.full((size[1], size[0], 3), (i * 5) % 255, np.uint8)
        vw.write(img)
    vw.release()
    return path


def write_frame_times(path: Path, t_ns: np.ndarray) -> Path:
    with open(path, "w") as f:
        f.write("frame,t_ns\n")
        f.writelines(f"{i},{int(t)}\n" for i, t in enumerate(t_ns))
    return path


def write_compass(path: Path, n: int = 60, empty_from: int | None = None) -> Path:
    head = []
    for p in ("PSML", "PSMR"):
        head += [f"{p}_position_{a}" for a in "xyz"] + [f"{p}_velocity_{a}" for a in "xyz"]
        head += [f"{p}_orientation_{a}" for a in "xyzw"] + [f"{p}_gripper_angle"]
    head += ["Needle_X", "Needle_Y", "left_holding", "left_contact", "right_holding", "right_contact",
             "needle_state", "label"]
    lines = [",".join(head)]
    for k in range(n):
        if empty_from is not None and k >= empty_from:
            lines.append("," * (len(head) - 1))
            continue
        row = []
        for side in (0, 1):
            row += [0.01 * k + side, 0.02, -0.03, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.5 + side]
        row += [100.0, 200.0, int(k >= n // 2), 0, 0, int(k >= n // 3), 2]
        lines.append(",".join(str(v) for v in row) + ("," + (f"G{1 + k * 3 // n}" if k % 2 == 0 else "-")))
    path.write_text("\n".join(lines) + "\n")
    return path
