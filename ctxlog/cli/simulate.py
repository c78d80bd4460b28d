"""`ctxlog simulate`: Raven II block-transfer demonstrations, sample logs, and replays."""

from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path

import typer

from ..errors import InputError, OutputError
from .output import console, handle_errors, progress


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)


@handle_errors
def simulate(
    output: Path | None = typer.Option(None, "--output", "-o", help="Output canonical log (.mcap)."),
    subject: int = typer.Option(1, "--subject", help="Subject (motion style) 1-5; others reuse them with variations."),
    trial: int = typer.Option(1, "--trial", help="Trial number (changes the block position and the motion)."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives a byte-identical log."),
    raw_dir: Path | None = typer.Option(None, "--raw-dir", help="Also write the raw Raven setup here: "
                                        "<stem>.csv (rostopic echo -p raven_state), <stem>.mp4, <stem>_frames.csv."),
    width: int = typer.Option(640, "--width", help="Video width (px)."),
    height: int = typer.Option(480, "--height", help="Video height (px)."),
    fps: float = typer.Option(30.0, "--fps", help="Video frame rate (Hz)."),
    jpeg_quality: int = typer.Option(90, "--jpeg-quality", min=1, max=100, help="JPEG quality of the MCAP frames."),
    sample_logs: Path | None = typer.Option(None, "--sample-logs", help="Regenerate the shipped sample logs "
                                            "(and manifest.json) into this directory, bit-exactly from their seeds."),
    only: list[str] = typer.Option([], "--only", help="With --sample-logs: just these logs (e.g. S1_T1)."),
    replay_from: Path | None = typer.Option(None, "--replay", help="Re-run the world on the trajectory of this "
                                            "canonical log (or Raven CSV): new video and /truth/events; "
                                            "kinematics, labels and /truth/fault are kept."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite existing outputs."),
    as_json: bool = typer.Option(False, "--json", help="Print a summary as JSON on stdout instead of the text "
                                 "(times in ns; with --sample-logs the manifest)."),
) -> None:
    """Simulate the Raven II debridement (block transfer) task: a two-arm demonstration at 1 kHz
    with a 30 fps endoscope video, subtask labels (/labels/subtask) and ground-truth events
    (/truth/events: block picked/released/dropped, drop failed, collisions), plus a sidecar
    <stem>.truth.json.

    \b
    Examples:
      ctxlog simulate --subject 2 --trial 3 --seed 7 -o S2_T3.mcap --raw-dir raw/
      ctxlog simulate --sample-logs sample_logs/ --force
      ctxlog simulate --replay injected.mcap -o replayed.mcap
      ctxlog simulate -o S1_T1.mcap --json
    """
    from ..sim.output import write_mcap, write_truth_json
    from ..sim.replay import generate

    modes = sum(x is not None for x in (sample_logs, replay_from))
    if modes > 1:
        raise typer.BadParameter("use either --sample-logs or --replay, not both")
    if sample_logs is not None:
        _samples(sample_logs, only, force, as_json)
        return
    if output is None:
        raise typer.BadParameter("-o/--output is required (except with --sample-logs)")
    if output.suffix != ".mcap":
        raise OutputError(f"{output}: the output must be an .mcap file")
    if not output.parent.is_dir():
        raise OutputError(f"{output}: directory {output.parent} does not exist")
    truth = output.with_name(output.stem + ".truth.json")
    for p in (output, truth):
        if p.exists() and not force:
            raise OutputError(f"{p}: exists (pass --force to replace it)")
    if replay_from is not None:
        res, labels = _replay(replay_from, seed, width, height, fps)
        write_mcap(res, output, jpeg_quality=jpeg_quality, overwrite=force,
                   source_files=[_source(replay_from)], keep_labels=labels)
    else:
        if width < 32 or height < 24:
            raise typer.BadParameter("--width/--height must be at least 32x24")
        res = generate(subject, trial, seed, width=width, height=height, fps=fps)
        if raw_dir is not None and not raw_dir.is_dir():
            raise OutputError(f"{raw_dir}: raw output directory does not exist")
        try:
            write_mcap(res, output, jpeg_quality=jpeg_quality, overwrite=force, raw_dir=raw_dir,
                       raw_stem=output.stem)
        except FileExistsError as err:
            raise OutputError(str(err)) from None
    write_truth_json(res, truth, name=output.stem, overwrite=force)
    t0 = int(res.left.t_ns[0])
    if as_json:
        typer.echo(json.dumps({
            "output": str(output), "truth": str(truth), "bytes": output.stat().st_size,
            "raw_dir": str(raw_dir) if raw_dir is not None and replay_from is None else None,
            "replay_of": str(replay_from) if replay_from is not None else None,
            "subject": subject, "trial": trial, "seed": seed,
            "start_ns": t0, "end_ns": int(res.left.t_ns[-1]), "duration_s": round(res.duration_s, 4),
            "samples_per_arm": len(res.left), "frames": len(res.frame_t_ns), "width": res.width,
            "height": res.height,
            "events": [e.to_dict() | {"t_s": round((e.start_ns - t0) / 1e9, 4)} for e in res.events],
        }, indent=2))
        return
    console.print(f"[bold]{output}[/]: {res.duration_s:.2f} s, {len(res.left)} samples/arm, "
                  f"{len(res.frame_t_ns)} frames {res.width}x{res.height}; ground truth {truth}")
    for e in res.events:
        console.print(f"  {(e.start_ns - t0) / 1e9:8.3f} s  {e.type}  "
                      + " ".join(f"{k}={v}" for k, v in e.meta.items()), highlight=False)


def _samples(out: Path, only: list[str], force: bool, as_json: bool = False) -> None:
    from ..sim.samples import SAMPLES, build_samples

    names = only or None
    if names and (bad := [n for n in names if n not in SAMPLES]):
        raise InputError(f"unknown sample log(s) {bad}; known: {', '.join(SAMPLES)}")
    todo = names or list(SAMPLES)
    it = iter(progress(todo, total=len(todo), description="sample logs"))
    next(it, None)

    def advance(_name: str) -> None:  # one step of the progress bar per finished log
        next(it, None)

    try:
        m = build_samples(out, names=names, overwrite=force, on_done=advance)
    except FileExistsError as err:
        raise OutputError(f"{err}") from None
    except Exception as err:
        from ..log import LogWriteError

        if isinstance(err, LogWriteError):
            raise OutputError(str(err)) from None
        raise
    if as_json:
        typer.echo(json.dumps({"output_dir": str(out), **m}, indent=2))
        return
    for e in m["logs"]:
        size = sum(f["bytes"] for f in e["files"].values())
        console.print(f"{e['name']:24s} {e['duration_s']:6.2f} s  {size / 1e6:5.2f} MB  "
                      + ", ".join(e["events"]), highlight=False)
    console.print(f"total {m['total_bytes'] / 1e6:.2f} MB in {out}")


def _source(path: Path) -> dict[str, object]:
    data = path.read_bytes()
    return {"path": path.name, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def _replay(src: Path, seed: int, width: int, height: int, fps: float):  # type: ignore[no-untyped-def]
    """Read a canonical log (converting a Raven CSV first) and replay its trajectory."""

    import numpy as np

    from ..log import Kinematics, LogReader, Meta, Topic
    from ..sim.motion import RIGHT_IDLE
    from ..sim.replay import FaultRecord, replay
    from ..sim.task import Scene

    if not src.exists():
        raise InputError(f"{src}: no such file")
    with tempfile.TemporaryDirectory() as tmp:
        path = src
        if src.suffix.lower() == ".csv":
            import converters

            path = Path(tmp) / (src.stem + ".mcap")
            converters.convert(src, path)
        with LogReader(path) as r:
            if not r.has(Topic.KIN_LEFT):
                raise InputError(f"{src}: no {Topic.KIN_LEFT} channel; replay needs the left arm")
            left = r.kinematics(Topic.KIN_LEFT)
            if left.grasper_angle is None:
                raise InputError(f"{src}: {Topic.KIN_LEFT} carries no grasper_angle")
            if r.has(Topic.KIN_RIGHT):
                right = r.kinematics(Topic.KIN_RIGHT)
                if right.position is None:
                    raise InputError(f"{src}: {Topic.KIN_RIGHT} carries no position; replay needs it")
            else:
                right = Kinematics(t_ns=left.t_ns, position=np.tile(RIGHT_IDLE, (len(left), 1)),
                                   grasper_angle=np.full(len(left), 0.9))
            labels = r.labels(Topic.LABEL_SUBTASK) if r.has(Topic.LABEL_SUBTASK) else None
            faults = ([FaultRecord(e.start_ns, e.end_ns, e.metadata) for e in r.events(Topic.TRUTH_FAULT)]
                      if r.has(Topic.TRUTH_FAULT) else [])
            prov = r.metadata().get(Meta.PROVENANCE, {})
    scene = None
    if "scene" in prov:
        try:
            scene = Scene.from_dict(json.loads(prov["scene"]))
        except (ValueError, TypeError) as err:
            raise InputError(f"{src}: provenance 'scene' is not valid JSON: {err}") from None
    keep: dict[str, str] = {k: prov[k] for k in ("subject", "trial", "name", "base", "fault") if k in prov}
    keep["replay_of"] = src.name
    res = replay(left, right, seed=seed, scene=scene, labels=labels, faults=faults, width=width,
                 height=height, fps=fps, provenance=keep)
    return res, labels
