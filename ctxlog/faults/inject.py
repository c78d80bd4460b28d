"""Write a faulty log: the fault applied to one arm's kinematics, plus its ground truth.

The output is a canonical MCAP with

* the faulty ``/kinematics/<arm>`` channel (same fields and channel metadata as the input);
* ``/truth/fault``: one ``foxglove.Event`` spanning the fault window, with ``type``,
  ``magnitude``, ``unit``, ``target`` (grasper target, rad), ``arm``, ``subtask``, ``direction``,
  ``mode``, ``start_ns``/``end_ns``, ``spec`` (the full spec as JSON);
* metadata ``ctxlog.fault``: the same keys plus the source file and its sha256, and how the
  consequences were obtained (``consequences`` = ``replayed`` or ``kinematics-only``).

For simulated logs (provenance ``source_format=sim``) the faulty trajectory is re-run through
:func:`ctxlog.sim.replay`, so the video and ``/truth/events`` (block dropped, drop failed, ...)
are real consequences of the fault. Other logs get the perturbed kinematics only, with their
video copied unchanged; analysis channels (``/ctxlog/...``) of the input are dropped because
they describe the fault-free data. The input file is never modified.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError, OutputError
from ..log import Kinematics, LogReader, LogWriter, Meta, Topic, rewrite
from .models import FaultSpec, FaultSpecError, ResolvedWindow, apply_fault

UNITS = {"jump": "m", "grasper": "rad", "scale": "1"}


class FaultInjectionError(InputError):
    """The fault cannot be applied to this log (missing channel, labels, bad window, ...)."""


@dataclass
class InjectionResult:
    """What ``inject`` wrote."""

    path: Path
    spec: FaultSpec
    window: ResolvedWindow
    consequences: str  # "replayed" (simulator re-run) or "kinematics-only"
    samples_changed: int
    truth_events: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "spec": self.spec.to_dict(),
                "start_ns": self.window.start_ns, "end_ns": self.window.end_ns,
                "subtask": self.window.subtask_id, "subtask_name": self.window.subtask_name,
                "consequences": self.consequences, "samples_changed": self.samples_changed,
                "truth_events": self.truth_events}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fault_record(spec: FaultSpec, win: ResolvedWindow) -> dict[str, str]:
    """The key/values of the ``/truth/fault`` event and the ``ctxlog.fault`` metadata."""
    rec = {
        "type": spec.kind, "magnitude": repr(float(spec.magnitude)), "unit": UNITS[spec.kind],
        "target": repr(float(spec.magnitude)) if spec.kind == "grasper" else "",
        "arm": spec.arm, "mode": spec.mode if spec.kind != "scale" else "",
        "ramp_s": f"{spec.ramp_s:g}" if spec.mode == "ramp" and spec.kind != "scale" else "",
        "direction": json.dumps(spec.unit_direction().round(6).tolist()) if spec.kind == "jump" else "",
        "subtask": "" if win.subtask_id is None else str(win.subtask_id),
        "subtask_name": win.subtask_name, "window": spec.window.describe(),
        "start_ns": str(win.start_ns), "end_ns": str(win.end_ns),
        "duration_s": f"{(win.end_ns - win.start_ns) / 1e9:.6f}",
        "seed": str(spec.seed), "spec": json.dumps(spec.to_dict(), sort_keys=True), "id": spec.digest(),
    }
    return rec


def _changed(a: Kinematics, b: Kinematics) -> int:
    import numpy as np

    diff = np.zeros(len(a), bool)
    for name in a.present:
        x, y = getattr(a, name), getattr(b, name)
        diff |= (x != y).reshape(len(a), -1).any(axis=1)
    return int(diff.sum())


def read_for_injection(src: Path, arm: str) -> tuple[Kinematics, Any, dict[str, str], dict[str, str]]:
    """(kinematics of ``arm``, subtask labels or None, channel metadata, provenance)."""
    topic = Topic.kinematics(arm)
    with LogReader(src) as r:
        if not r.has(topic):
            raise FaultInjectionError(f"{src}: no {topic} channel (kinematics channels: "
                                      f"{', '.join(r.kinematics_topics()) or 'none'})")
        kin = r.kinematics(topic)
        labels = r.labels(Topic.LABEL_SUBTASK) if r.has(Topic.LABEL_SUBTASK) else None
        meta = dict(r.channel(topic).metadata)
        prov = r.metadata().get(Meta.PROVENANCE, {})
    return kin, labels, meta, prov


def inject(src: str | os.PathLike[str], dst: str | os.PathLike[str], spec: FaultSpec, *,
           replay: bool | None = None, overwrite: bool = False) -> InjectionResult:
    """Write ``dst`` = ``src`` with ``spec`` injected (see the module docstring).

    ``replay``: None = replay through the simulator when the log is simulated; True = require
    it (error if the log is not simulated); False = kinematics only.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise OutputError(f"{dst}: the faulty log would overwrite its input; choose another path")
    if dst.exists() and not overwrite:
        raise OutputError(f"{dst}: exists (pass --force to replace it)")
    kin, labels, ch_meta, prov = read_for_injection(src, spec.arm)
    try:
        faulty, win = apply_fault(kin, spec, labels)
    except FaultSpecError as err:
        raise FaultInjectionError(f"{src}: {err}") from None
    rec = fault_record(spec, win)
    is_sim = prov.get("source_format") == "sim"
    if replay is True and not is_sim:
        raise FaultInjectionError(f"{src}: replay needs a simulated log (provenance source_format="
                                  f"{prov.get('source_format', '?')!r}, expected 'sim')")
    do_replay = is_sim if replay is None else replay
    meta = rec | {"source": str(src), "source_sha256": _sha256(src),
                  "consequences": "replayed" if do_replay else "kinematics-only"}
    topic = Topic.kinematics(spec.arm)
    if do_replay:
        events = _replay(src, dst, spec.arm, faulty, rec, meta, overwrite)
        with LogReader(dst) as r:
            faulty = r.kinematics(topic)  # with the IK-consistent joints and orientation
    else:
        events = []

        def add(w: LogWriter) -> None:
            w.write_kinematics(topic, faulty, ch_meta)
            w.write_events(Topic.TRUTH_FAULT, [(win.start_ns, win.end_ns - 1, rec)],
                           {"kind": "fault"})
            w.add_metadata(Meta.FAULT, meta)

        rewrite(src, dst, drop=lambda t: t in (topic, Topic.TRUTH_FAULT) or t.startswith(Topic.ANALYSIS_PREFIX),
                add=add, overwrite=overwrite)
    return InjectionResult(dst, spec, win, meta["consequences"], _changed(kin, faulty), events)


def faulty_kinematics(src: str | os.PathLike[str], spec: FaultSpec) -> tuple[Kinematics, ResolvedWindow]:
    """The faulty ``/kinematics/<spec.arm>`` of ``src`` and the fault window, in memory, as
    :func:`inject` writes them (for a simulated log: joints and orientation of the perturbed
    samples recomputed by the simulator's inverse kinematics), without the world's replay.
    For studies that run many faults on one log; ``src`` is only read."""
    src = Path(src)
    kin, labels, _, prov = read_for_injection(src, spec.arm)
    try:
        faulty, win = apply_fault(kin, spec, labels)
    except FaultSpecError as err:
        raise FaultInjectionError(f"{src}: {err}") from None
    if prov.get("source_format") == "sim" and spec.arm == "left":
        faulty = _with_ik(src, kin, faulty, prov.get("scene"))
    return faulty, win


def _with_ik(src: Path, orig: Kinematics, faulty: Kinematics, scene_json: str | None) -> Kinematics:
    """Recompute joints and orientation of the perturbed samples with the simulator's RCM
    inverse kinematics, so every channel stays consistent; other samples keep their values."""
    import numpy as np

    from ..sim.motion import arms, kinematics_from_path, roll_wrist
    from ..sim.task import Scene

    scene = Scene.from_dict(json.loads(scene_json)) if scene_json else Scene()
    arm = arms(scene)[0]
    roll, wrist = roll_wrist(arm, orig)
    if faulty.position is None:
        raise FaultInjectionError(f"{src}: {Topic.KIN_LEFT} carries no position; the simulator's inverse "
                                  "kinematics needs it")
    pos_d = faulty.position_desired if faulty.position_desired is not None else faulty.position
    g = faulty.grasper_angle if faulty.grasper_angle is not None else np.ones(len(faulty))
    ik = kinematics_from_path(arm, faulty.t_ns, faulty.position, pos_d, g, roll, wrist)
    changed = np.zeros(len(orig), bool)
    for name in orig.present:
        changed |= (getattr(orig, name) != getattr(faulty, name)).reshape(len(orig), -1).any(axis=1)
    out = faulty.copy()
    for name in ("joint_positions", "orientation"):
        if getattr(out, name) is not None and getattr(ik, name) is not None:
            getattr(out, name)[changed] = getattr(ik, name)[changed]
    return out


def _replay(src: Path, dst: Path, arm: str, faulty: Kinematics, rec: dict[str, str],
            meta: dict[str, str], overwrite: bool) -> list[dict[str, Any]]:
    """Re-run the simulator's world on the faulty trajectory and write the faulty log.

    Block physics and ``/truth/events`` come from :func:`ctxlog.sim.replay.replay`. Video
    frames before the fault onset show the same world as the fault-free log, so they are copied
    from it byte for byte; frames from the onset on are rendered from the replayed world at the
    original capture times (same camera model and seed). Everything else (right arm, labels,
    provenance, attachments) is copied from the input.
    """
    from ..sim.camera import Renderer, encode_jpeg
    from ..sim.motion import arms
    from ..sim.replay import FaultRecord, replay
    from ..sim.task import Scene
    from ..sim.world import truth_channel_metadata

    if arm != "left":
        raise FaultInjectionError(f"{src}: the simulator's block follows the left tool; a replayed "
                                  f"fault must target arm 'left', got {arm!r} (use --no-replay)")
    with LogReader(src) as r:
        left = r.kinematics(Topic.KIN_LEFT)
        right = r.kinematics(Topic.KIN_RIGHT) if r.has(Topic.KIN_RIGHT) else left.copy()
        labels = r.labels(Topic.LABEL_SUBTASK) if r.has(Topic.LABEL_SUBTASK) else None
        prov = r.metadata().get(Meta.PROVENANCE, {})
        ch_meta = dict(r.channel(Topic.KIN_LEFT).metadata)
        cams = r.camera_topics()
        cam_meta = {c: dict(r.channel(c).metadata) for c in cams}
    faulty = _with_ik(src, left, faulty, prov.get("scene"))
    scene = Scene.from_dict(json.loads(prov["scene"])) if prov.get("scene") else None
    seed = int(prov.get("seed", "0") or 0)
    start, end = int(rec["start_ns"]), int(rec["end_ns"])
    res = replay(faulty, right, seed=seed, scene=scene, labels=labels,
                 faults=[FaultRecord(start, end - 1, rec)])
    # the first frame whose world may differ: the fault onset (the world only looks back)
    changed = _first_difference(left, faulty)
    onset = start if changed is None else min(start, changed)

    def add(w: LogWriter) -> None:
        w.write_kinematics(Topic.KIN_LEFT, faulty, ch_meta)
        w.write_events(Topic.TRUTH_EVENTS, [(e.start_ns, e.end_ns, e.metadata()) for e in res.events],
                       metadata=truth_channel_metadata("ctxlog.sim world model (replayed by ctxlog inject)"))
        w.write_events(Topic.TRUTH_FAULT, [(start, end - 1, rec)], {"kind": "fault"})
        w.add_metadata(Meta.FAULT, meta)
        with LogReader(src) as r:
            for cam in cams:
                cm = cam_meta[cam]
                renderer = None
                quality = int(cm.get("jpeg_quality", "90") or 90)
                name = cam.rsplit("/", 1)[-1]
                for fr in r.frames(cam):
                    if fr.t_ns < onset:
                        w.add_frame(cam, fr.t_ns, fr.data, frame_id=fr.frame_id, fmt=fr.format, metadata=cm)
                        continue
                    if renderer is None:
                        img0 = fr.image()
                        renderer = Renderer(res.scene, arms(res.scene), width=img0.shape[1],
                                            height=img0.shape[0], seed=seed)
                    st = res.frame_state(fr.t_ns)
                    img = renderer.render((fr.t_ns - int(faulty.t_ns[0])) / 1e9, st["block"], st["left"],
                                          st["right"])
                    w.add_frame(cam, fr.t_ns, encode_jpeg(img, quality), frame_id=fr.frame_id or name,
                                metadata=cm)

    drop_topics = {Topic.KIN_LEFT, Topic.TRUTH_EVENTS, Topic.TRUTH_FAULT, *cams}
    rewrite(src, dst, drop=lambda t: t in drop_topics or t.startswith(Topic.ANALYSIS_PREFIX), add=add,
            overwrite=overwrite)
    return [e.to_dict() for e in res.events]


def _first_difference(a: Kinematics, b: Kinematics) -> int | None:
    """Time (ns) of the first sample where any field of ``b`` differs from ``a``."""
    import numpy as np

    diff = np.zeros(len(a), bool)
    for name in a.present:
        diff |= (getattr(a, name) != getattr(b, name)).reshape(len(a), -1).any(axis=1)
    idx = np.flatnonzero(diff)
    return int(a.t_ns[idx[0]]) if idx.size else None
