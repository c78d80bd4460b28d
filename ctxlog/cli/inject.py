"""`ctxlog inject`: write a faulty copy of a log with the fault's ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ..errors import InputError
from ..faults import FAULT_KINDS, FaultSpec, Window, inject
from .output import console, handle_errors


class BadFaultOption(InputError):
    """A fault option on the command line is malformed."""


def register(app: typer.Typer) -> None:
    app.command("inject")(inject_cmd)


def _direction(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise BadFaultOption(f"--direction {text!r}: expected three comma-separated numbers, e.g. 0,0,1")
    return v  # type: ignore[return-value]


def _subtask(text: str | None) -> int | str | None:
    if text is None:
        return None
    return int(text) if text.lstrip("-").isdigit() else text


@handle_errors
def inject_cmd(
    src: Path = typer.Argument(..., help="Fault-free canonical log (.mcap); never modified."),
    dst: Path = typer.Argument(..., help="Faulty log to write."),
    kind: str = typer.Option(..., "--type", "-t", help=f"Fault type: {', '.join(FAULT_KINDS)}."),
    magnitude: float = typer.Option(..., "--magnitude", "-m",
                                    help="jump: offset in m; grasper: target angle in rad (0.1-1.4); "
                                         "scale: factor on position increments."),
    subtask: str = typer.Option(None, "--subtask", help="Window in this ground-truth subtask (id or name)."),
    occurrence: int = typer.Option(0, "--occurrence", help="Which span of --subtask (0 = first)."),
    offset: float = typer.Option(0.0, "--offset", help="Start this fraction into the subtask span (0-1)."),
    start: float = typer.Option(None, "--start", help="Window start, s after the first sample."),
    fraction: float = typer.Option(None, "--fraction", help="Window start as a fraction of the trajectory."),
    end_fraction: float = typer.Option(None, "--end-fraction", help="Window end as a fraction."),
    duration: float = typer.Option(None, "--duration", "-d", help="Window length in s (default: to the "
                                                                  "end of the subtask / log)."),
    arm: str = typer.Option("left", "--arm", help="Arm whose kinematics are perturbed."),
    direction: str = typer.Option(None, "--direction", help="Jump direction x,y,z (normalized); "
                                                            "default: random from --seed."),
    mode: str = typer.Option("step", "--mode", help="Grasper fault: step or ramp."),
    ramp: float = typer.Option(0.5, "--ramp", help="Grasper ramp length in s."),
    seed: int = typer.Option(0, "--seed", help="Seed for the random jump direction."),
    replay: bool = typer.Option(None, "--replay/--no-replay",
                                help="Re-run the simulator on the faulty trajectory (default: when the "
                                     "log is simulated, provenance source_format=sim)."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite DST if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Inject one fault into a log: a sudden Cartesian jump, a grasper forced to an angle, or a
    wrong scale factor on motion increments, inside a window given by subtask, time or fraction.

    The output carries the faulty kinematics, a /truth/fault event and ctxlog.fault metadata.
    For simulated logs the simulator re-runs the faulty trajectory, so video and /truth/events
    (block dropped, drop failed, collisions) are consequences of the fault.

    Example: ctxlog inject sample_logs/S1_T1.mcap /tmp/drop.mcap -t grasper -m 0.8
    --subtask "Moving to the receptacle" --duration 1
    """
    spec = FaultSpec(kind, magnitude, Window(subtask=_subtask(subtask), occurrence=occurrence,
                                             offset_frac=offset, start_s=start, start_frac=fraction,
                                             end_frac=end_fraction, duration_s=duration),
                     arm=arm, direction=_direction(direction), mode=mode, ramp_s=ramp, seed=seed)
    from ..faults import FaultSpecError

    try:
        spec.validate()
    except FaultSpecError as err:
        raise BadFaultOption(str(err)) from None
    res = inject(src, dst, spec, replay=replay, overwrite=force)
    if as_json:
        typer.echo(json.dumps(res.to_dict(), indent=1))
        return
    w = res.window
    console.print(f"wrote {dst}: {spec.kind} {spec.magnitude:g} on {arm} arm, "
                  f"{(w.end_ns - w.start_ns) / 1e9:.3f} s window"
                  + (f" in subtask {w.subtask_id} ({w.subtask_name})" if w.subtask_id is not None else "")
                  + f", {res.samples_changed} samples changed, consequences: {res.consequences}",
                  highlight=False)
    for e in res.truth_events:
        console.print(f"  truth: {e.get('type')} at {(e['start_ns'] - w.start_ns) / 1e9:+.3f} s from fault onset",
                      highlight=False)
