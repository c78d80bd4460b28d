"""The shipped sample logs (sample_logs/): their specifications, seeds and regeneration.

Ten fault-free demonstrations (5 subjects x 2 trials) and three fault-injected replays whose
fault is added to a shipped demonstration's trajectory. ``build_samples(dir)`` regenerates
everything bit-exactly from the seeds below (same numpy/OpenCV builds).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..log import Labels
from .faults import Fault, perturb
from .motion import arms, demonstration
from .output import VIDEO_EXT, write_mcap, write_truth_json
from .replay import SimResult, replay
from .task import SUBTASKS

# Shipped video geometry: small, to keep sample_logs/ under 25 MB (generate more at 640x480).
SAMPLE_WIDTH, SAMPLE_HEIGHT, SAMPLE_JPEG_QUALITY = 192, 144, 40


@dataclass(frozen=True)
class SampleSpec:
    name: str
    subject: int
    trial: int
    seed: int
    raw: bool = False
    base: str = ""  # fault logs: the demonstration whose trajectory is perturbed
    fault: dict[str, Any] | None = None  # type, subtask, at (fraction), duration_s|None, magnitude


DEMOS = [SampleSpec(f"S{s}_T{k}", s, k, 1000 * s + k, raw=(s, k) in ((1, 1), (5, 1)))
         for s in range(1, 6) for k in (1, 2)]
FAULTS = [
    SampleSpec("F1_grasper_open", 1, 2, 9101, base="S1_T2",
               fault={"type": "grasper_open", "subtask": 3, "at": 0.5, "duration_s": 0.8,
                      "magnitude": 0.9, "ramp_s": 0.03}),
    SampleSpec("F2_grasper_closed_drop", 5, 2, 9102, base="S5_T2",
               fault={"type": "grasper_closed", "subtask": 5, "at": 0.0, "duration_s": None,
                      "magnitude": 0.6, "ramp_s": 0.03}),
    SampleSpec("F3_jump", 3, 1, 9103, base="S3_T1",
               fault={"type": "cartesian_jump", "subtask": 1, "at": 0.45, "duration_s": 0.35,
                      "magnitude": 0.05, "direction": [0.0, 0.0, -1.0], "ramp_s": 0.005}),
]
SAMPLES = {s.name: s for s in [*DEMOS, *FAULTS]}


def fault_window(labels: Labels, t_end_ns: int, spec: dict[str, Any]) -> tuple[int, int]:
    """Absolute [start, end] ns of a fault placed at a fraction of a subtask."""
    span = next((a, b) for a, b, i in labels.spans() if i == spec["subtask"])
    start = span[0] + round(spec.get("at", 0.0) * (span[1] - span[0]))
    dur = spec.get("duration_s")
    end = t_end_ns if dur is None else min(start + round(dur * 1e9), t_end_ns)
    return start, end


def simulate_sample(spec: SampleSpec, *, width: int = SAMPLE_WIDTH,
                    height: int = SAMPLE_HEIGHT) -> SimResult:
    """The SimResult of one sample log (fault logs: the base demo perturbed, then replayed)."""
    base = SAMPLES[spec.base] if spec.base else spec
    demo = demonstration(base.subject, base.trial, base.seed)
    labels = Labels.from_samples(demo.left.t_ns, demo.subtask, dict(SUBTASKS))
    prov: dict[str, Any] = {"subject": str(base.subject), "trial": str(base.trial),
                            "name": spec.name}
    left, faults = demo.left, []
    if spec.fault is not None:
        f = spec.fault
        start, end = fault_window(labels, int(demo.left.t_ns[-1]), f)
        fault = Fault(f["type"], start, end, float(f["magnitude"]),
                      list(f.get("direction", [0.0, 0.0, -1.0])), float(f.get("ramp_s", 0.03)))
        left = perturb(demo.left, arms(demo.scene)[0], fault)
        faults = [fault.record()]
        prov |= {"base": spec.base, "base_seed": str(base.seed), "fault": json.dumps(f)}
    return replay(left, demo.right, seed=spec.seed, scene=demo.scene, labels=labels,
                  faults=faults, width=width, height=height, provenance=prov)


def _digest(path: Path) -> dict[str, Any]:
    return {"bytes": path.stat().st_size, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def build_sample(spec: SampleSpec, out_dir: str | os.PathLike[str], *, overwrite: bool = False,
                 with_raw: bool | None = None) -> dict[str, Any]:
    """Write ``<name>.mcap``, ``<name>.truth.json`` (and the raw setup) and describe them."""
    out = Path(out_dir)
    res = simulate_sample(spec)
    raw = spec.raw if with_raw is None else with_raw
    raw_dir = out / "raw" if raw else None
    if raw_dir is not None:
        raw_dir.mkdir(parents=True, exist_ok=True)
    # the shipped set keeps the container layout it was made with (frames in mcap's shared
    # chunks): it regenerates bit for bit, and an evaluation campaign, which draws each log's
    # faults from its content hash, stays the one docs/results.md reports
    mcap = write_mcap(res, out / f"{spec.name}.mcap", jpeg_quality=SAMPLE_JPEG_QUALITY,
                      overwrite=overwrite, raw_dir=raw_dir, raw_stem=spec.name, frame_chunks=False)
    truth = write_truth_json(res, out / f"{spec.name}.truth.json", name=spec.name,
                             overwrite=overwrite)
    files = [mcap, truth]
    if raw_dir is not None:
        files += [raw_dir / f"{spec.name}.csv", raw_dir / f"{spec.name}{VIDEO_EXT}",
                  raw_dir / f"{spec.name}_frames.csv"]
    t0 = int(res.left.t_ns[0])
    return {
        **{k: v for k, v in asdict(spec).items() if k != "raw"},
        "kind": "fault" if spec.fault else "demonstration",
        "duration_s": round(res.duration_s, 3),
        "samples": len(res.left), "frames": len(res.frame_t_ns),
        "video": f"{res.width}x{res.height} JPEG q{SAMPLE_JPEG_QUALITY}",
        "events": [f"{e.type}@{(e.start_ns - t0) / 1e9:.3f}s" for e in res.events],
        "files": {str(p.relative_to(out)): _digest(p) for p in files},
    }


def build_samples(out_dir: str | os.PathLike[str], *, names: Iterable[str] | None = None,
                  overwrite: bool = False,
                  on_done: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Regenerate the sample logs into ``out_dir`` and write its ``manifest.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wanted = list(names) if names else list(SAMPLES)
    unknown = [n for n in wanted if n not in SAMPLES]
    if unknown:
        raise KeyError(f"unknown sample log(s) {unknown}; known: {list(SAMPLES)}")
    entries = []
    for name in wanted:
        entries.append(build_sample(SAMPLES[name], out, overwrite=overwrite))
        if on_done is not None:
            on_done(name)
    manifest = {"generator": "ctxlog simulate --sample-logs", "logs": entries,
                "total_bytes": sum(f["bytes"] for e in entries for f in e["files"].values())}
    if names is None:
        for fname, text in (("manifest.json", json.dumps(manifest, indent=1) + "\n"),
                            ("README.md", readme(manifest))):
            part = out / (fname + ".part")
            part.write_text(text)
            os.replace(part, out / fname)
    return manifest


def readme(manifest: dict[str, Any]) -> str:
    """sample_logs/README.md, generated from the manifest (so it always matches the files)."""
    rows = []
    for e in manifest["logs"]:
        size = sum(f["bytes"] for f in e["files"].values())
        what = (f"{e['fault']['type']} on {e['base']} (subtask {e['fault']['subtask']})"
                if e["fault"] else f"subject {e['subject']}, trial {e['trial']}")
        raw = " + raw" if any(k.startswith("raw/") for k in e["files"]) else ""
        rows.append(f"| `{e['name']}` | {what}{raw} | {e['seed']} | {e['duration_s']:.2f} | "
                    f"{e['frames']} | {size / 1e6:.2f} | {', '.join(e['events'])} |")
    table = "\n".join(rows)
    return f"""# Sample logs (simulated Raven II block transfer)

Generated by `ctxlog simulate --sample-logs sample_logs/ --force` (ctxlog/sim/samples.py), bit-exactly
from the seeds below; `manifest.json` lists every file with its size and SHA-256. The simulator,
its calibration and ground-truth rules are described in docs/simulator.md.

- `<name>.mcap`: canonical log (docs/log-format.md): `/kinematics/left|right` at 1 kHz (position,
  orientation, 8 joint positions, grasper angle, desired position; SI units), `/camera/endoscope`
  (30 fps JPEG, {SAMPLE_WIDTH}x{SAMPLE_HEIGHT} quality {SAMPLE_JPEG_QUALITY} here to keep the set small; `ctxlog simulate`
  renders 640x480 by default), `/labels/subtask` (ground truth), `/truth/events` (block picked /
  released / dropped unintended / in receptacle, drop failed, collisions, exact ns times), and
  for fault logs `/truth/fault` (type, magnitude, unit, start/end). Provenance metadata:
  `source_format=sim`, subject, trial, seed, `task=debridement`, `robot=raven2`, scene.
- `<name>.truth.json`: the same ground truth as JSON (subtask spans, events, faults, scene).
- `raw/<name>.csv`, `raw/<name>.mp4`, `raw/<name>_frames.csv`: the raw Raven setup of two
  demonstrations: `raven_state` as `rostopic echo -p` writes it (`%time`, `field.hdr.*`,
  `field.runlevel`, `field.pos0..5` / `field.pos_d0..5` integer micrometres, `field.ori0..17`,
  `field.jpos0..15` degrees, `field.grasp_d0..1` rad, `field.seg_label`), the video (mp4v) and its
  frame capture times (`frame,t_ns`). Feed them to the Raven converter.

Fault logs perturb the named demonstration's left-arm trajectory additively (grasper angle, or
measured + desired position for the jump), recompute the joints, and replay the world, so the
outcome (block dropped, drop failed, collision) follows from the physics.

| log | content | seed | duration s | frames | MB | events (time from start) |
|---|---|---|---|---|---|---|
{table}

Total: {manifest['total_bytes'] / 1e6:.2f} MB (limit 25 MB).
"""
