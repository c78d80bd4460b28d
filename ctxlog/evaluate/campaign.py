"""Fault-injection campaigns: a grid of faults over a set of logs, run in parallel, resumable.

A campaign is a grid (scenario x magnitude x target subtask x duration x seed) over logs. Each
cell is a *run* with a deterministic id (a hash of the input log's sha256, the fault spec, the
margins, the model and the code version): the run injects the fault (replaying the simulator for
simulated logs), annotates the faulty log at every margin, and records

* the faulty log path and the fault window,
* the ground-truth outcome from the simulator (``/truth/events``: failure or not, which, when),
* per margin, the annotate summary: violations (count, first time, first time after the fault
  onset), vision failures, time to react,

as ``<out>/runs/<run_id>.json``, written atomically. A run whose result file exists is never
redone, so an interrupted campaign resumes where it stopped and a second identical call does no
work. Runs execute in a ``ProcessPoolExecutor`` (default 2 workers).

Models: ``model = "all"`` learns one model on every fault-free log (the study's protocol: the
demonstration a fault is injected into is also in the training set); ``model = "loso"`` learns,
for each subject, a model on the *other* subjects' logs, so a fault is never judged by a model
that saw the demonstration it was injected into (stricter); a path uses that model file.
``compare_models = ["loso"]`` annotates every faulty log with further models too (results under
``by_model``), so one campaign (one injection per run) scores both protocols.

Grid file (TOML)::

    [campaign]
    logs = ["sample_logs/S*_T*.mcap"]    # globs, relative to the TOML file's directory
    margins = ["0", "1", "calibrated"]   # constraint margins in sd (or "calibrated")
    seeds = [0, 1]
    model = "loso"
    controls = true                       # one fault-free run per log (scenario "none")
    vision = true

    [[scenario]]
    name = "sudden jump"
    kind = "jump"                         # jump | grasper | scale
    magnitude = [0.01, 0.02]              # m (jump), rad (grasper target), factor (scale)
    subtask = ["Moving to the block", "Moving to the receptacle"]
    duration_s = [0.3]
    offset_frac = [0.2, 0.6]              # range the seed draws the start inside the subtask from
    arm = "left"
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import CtxlogError, InputError, OutputError
from ..faults import FaultSpec, Window, inject
from ..log import LogReader, Meta, Topic
from ..sim.world import event_si
from . import analyzer
from .results import RESULT_FORMAT, RunResult

CAMPAIGN_FORMAT = 2  # in run ids and campaign.json: 2 = summaries keep the causal violations' steps (risk model)
# result files of the same runs: 3 only renames the summaries' "path" to "decoding" (read migrated)
RUN_FORMATS = (CAMPAIGN_FORMAT, RESULT_FORMAT)
RUN_PROCESSES = 2  # the runs' worker processes when no --workers is given (each run is a process of its own)


class CampaignError(InputError):
    """A campaign grid is malformed or names logs that do not exist."""


# ------------------------------------------------------------------------------------------
# Grid


@dataclass
class Scenario:
    """One row of the grid: a fault kind and the values to sweep."""

    name: str
    kind: str
    magnitude: list[float]
    subtask: list[int | str] = field(default_factory=list)
    duration_s: list[float | None] = field(default_factory=lambda: [None])
    start_frac: list[float] = field(default_factory=list)  # alternative to subtask windows
    offset_frac: tuple[float, float] = (0.2, 0.6)
    arm: str = "left"
    mode: str = "step"
    ramp_s: float = 0.5
    direction: tuple[float, float, float] | None = None

    def faults(self, seed: int) -> list[FaultSpec]:
        """Every fault of this scenario for one seed (seed -> start offset, jump direction)."""
        out = []
        targets: list[tuple[str, Any]] = [("subtask", s) for s in self.subtask]
        targets += [("start_frac", f) for f in self.start_frac]
        if not targets:
            raise CampaignError(f"scenario {self.name!r}: give subtask = [...] or start_frac = [...]")
        for mag, (how, tgt), dur in product(self.magnitude, targets, self.duration_s):
            key = json.dumps([self.name, mag, tgt, dur, seed])
            rng = np.random.default_rng(int(hashlib.sha256(key.encode()).hexdigest()[:8], 16))
            lo, hi = self.offset_frac
            off = float(round(rng.uniform(lo, hi), 4))
            if how == "subtask":
                win = Window(subtask=tgt, offset_frac=off, duration_s=dur)
            else:
                win = Window(start_frac=float(tgt), duration_s=dur)
            spec = FaultSpec(self.kind, float(mag), win, arm=self.arm, direction=self.direction,
                             mode=self.mode, ramp_s=self.ramp_s, seed=int(rng.integers(1 << 31)))
            spec.validate()
            out.append(spec)
        return out


@dataclass
class CampaignConfig:
    """Logs x scenarios x seeds, plus how every run is annotated."""

    logs: list[Path]
    scenarios: list[Scenario]
    seeds: list[int] = field(default_factory=lambda: [0])
    margins: list[str] = field(default_factory=lambda: ["0", "1", "calibrated"])
    model: str = "loso"
    compare_models: list[str] = field(default_factory=list)
    controls: bool = True
    vision: bool = True
    train_logs: list[Path] = field(default_factory=list)  # fault-free logs to learn from (default: logs)
    per_scenario: int | None = None  # keep this many (log x fault) runs per scenario (see subsample)
    learn: dict[str, Any] = field(default_factory=dict)  # options of `ctxlog learn` for learned models

    @staticmethod
    def from_toml(path: str | os.PathLike[str], overrides: dict[str, Any] | None = None) -> CampaignConfig:
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise CampaignError(f"{path}: no such grid file") from None
        except tomllib.TOMLDecodeError as err:
            raise CampaignError(f"{path}: not valid TOML: {err}") from None
        return CampaignConfig.from_dict(doc, base=path.parent, where=str(path), overrides=overrides)

    @staticmethod
    def from_dict(doc: dict[str, Any], base: Path = Path("."), where: str = "grid",
                  overrides: dict[str, Any] | None = None) -> CampaignConfig:
        c = dict(doc.get("campaign", {}))
        c.update({k: v for k, v in (overrides or {}).items() if v is not None})
        logs = expand_logs(c.get("logs", []), base, where)
        train = expand_logs(c.get("train_logs", []), base, where) if c.get("train_logs") else []
        scen = []
        for i, s in enumerate(doc.get("scenario", [])):
            s = dict(s)
            try:
                for k in ("magnitude", "subtask", "duration_s", "start_frac"):
                    if k in s and not isinstance(s[k], list):
                        s[k] = [s[k]]
                if "offset_frac" in s:
                    s["offset_frac"] = tuple(s["offset_frac"])
                if "direction" in s:
                    s["direction"] = tuple(s["direction"])
                scen.append(Scenario(**s))
            except TypeError as err:
                raise CampaignError(f"{where}: [[scenario]] #{i + 1}: {err}") from None
        if not scen:
            raise CampaignError(f"{where}: no [[scenario]] tables")
        return CampaignConfig(
            logs=logs, scenarios=scen, seeds=[int(x) for x in c.get("seeds", [0])],
            margins=[str(m) for m in c.get("margins", ["0", "1", "calibrated"])],
            model=_model_path(str(c.get("model", "loso")), base),
            compare_models=[_model_path(str(m), base) for m in c.get("compare_models", [])],
            controls=bool(c.get("controls", True)),
            vision=bool(c.get("vision", True)), train_logs=train,
            per_scenario=int(c["per_scenario"]) if c.get("per_scenario") else None,
            learn=dict(c.get("learn", {})))


def _model_path(model: str, base: Path) -> str:
    if model in ("loso", "all") or Path(model).is_absolute():
        return model
    return str(base / model)


def expand_logs(patterns: Iterable[str | os.PathLike[str]], base: Path, where: str) -> list[Path]:
    out: list[Path] = []
    for p in patterns:
        p = Path(p)
        pat = str(p if p.is_absolute() else base / p)
        hits = sorted(Path(x) for x in glob.glob(pat))
        if not hits:
            raise CampaignError(f"{where}: logs pattern {str(p)!r} matches no file (looked in {base})")
        out.extend(h for h in hits if h not in out)
    return out


# ------------------------------------------------------------------------------------------
# Runs


@dataclass
class RunSpec:
    """One run: everything that determines its result (and so its id)."""

    log: str
    log_sha256: str
    subject: str
    scenario: str
    fault: dict[str, Any] | None  # FaultSpec.to_dict(), None for a fault-free control run
    margins: list[str]
    model: str  # model file path
    model_sha256: str
    vision: bool
    model_name: str = ""
    extra_models: dict[str, str] = field(default_factory=dict)  # name -> model path
    extra_model_sha256: dict[str, str] = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        key = {"v": CAMPAIGN_FORMAT, "ctxlog": __version__, "log": self.log_sha256,
               "scenario": self.scenario, "fault": self.fault, "margins": self.margins,
               "model": self.model_sha256, "vision": self.vision}
        if self.extra_models:
            key["extra"] = self.extra_model_sha256
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"run_id": self.run_id}


def sha256_file(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def log_subject(path: Path) -> str:
    """Subject id of a log: provenance ``subject``, else the file-name prefix (S3_T1 -> S3)."""
    with LogReader(path) as r:
        s = r.metadata().get(Meta.PROVENANCE, {}).get("subject", "")
    if s:
        return str(s)
    stem = path.stem
    return stem.split("_T")[0] if "_T" in stem else stem


SUBSAMPLE_PROVENANCE = ("subject", "trial", "seed")  # what identifies a simulated demonstration


def subsample_identity(path: Path, sha256: str) -> dict[str, str]:
    """What a log is to the per-scenario subsample: its provenance ``subject``, ``trial`` and
    simulator ``seed`` (``ctxlog.provenance``), so a log regenerated with other bytes (same
    demonstration, e.g. new event strings) keeps its runs. A log without all three (no provenance,
    or a converted real log, which has no seed) falls back to its file's sha256 (``sha256``)."""
    with LogReader(path) as r:
        prov = r.metadata().get(Meta.PROVENANCE, {})
    ident = {k: str(prov.get(k, "")) for k in SUBSAMPLE_PROVENANCE}
    if all(ident.values()):
        return ident
    return {"sha256": sha256}


def subsample(cell: list[RunSpec], keep: int, identity: dict[str, dict[str, str]]) -> list[RunSpec]:
    """The ``keep`` runs of ``cell`` (in cell order) with the smallest
    sha256([identity of the run's log, fault]); ``identity``: :func:`subsample_identity` by log
    path. Deterministic, and independent of the model files and of the log files' bytes."""
    key = {id(r): hashlib.sha256(json.dumps([identity[r.log], r.fault], sort_keys=True).encode()).hexdigest()
           for r in cell}
    kept = {id(r) for r in sorted(cell, key=lambda r: key[id(r)])[:keep]}
    return [r for r in cell if id(r) in kept]


def write_json_atomic(path: Path, doc: Any) -> None:
    part = path.with_name(path.name + ".part")
    part.write_text(json.dumps(doc, indent=1, sort_keys=True, allow_nan=True))
    os.replace(part, path)


def prepare_models(kind: str, cfg: CampaignConfig, out: Path, subjects: dict[Path, str],
                   on_progress: Callable[[str], None] | None = None,
                   learn_workers: int | None = None) -> dict[str, Path]:
    """Model file per subject for ``kind`` ("all", "loso" or a path), learned once and cached
    under out/models (the cache key is the training logs' sha256 and the ctxlog version).
    ``learn_workers``: the threads of each ``learn`` (None: one per CPU; a model is the same
    with any number, so it is not in the key); ``learn.workers`` in the grid wins."""
    if kind not in ("loso", "all"):
        p = Path(kind)
        if not p.is_file():
            raise CampaignError(f"model {p}: no such file")
        return {s: p for s in set(subjects.values())}
    train = cfg.train_logs or cfg.logs
    train_subj = {p: (subjects[p] if p in subjects else log_subject(p)) for p in train}
    shas = {p: sha256_file(p) for p in train}
    mdir = out / "models"
    mdir.mkdir(parents=True, exist_ok=True)
    models: dict[str, Path] = {}
    folds = {s: sorted(p for p, ps in train_subj.items() if ps != s) for s in sorted(set(subjects.values()))} \
        if kind == "loso" else {"*": sorted(train)}
    for s, fold in folds.items():
        if not fold:
            raise CampaignError(f"leave-one-subject-out: no training logs without subject {s}")
        key_doc: list[Any] = [*sorted(shas[p] for p in fold), __version__]
        if cfg.learn:
            key_doc.append(cfg.learn)
        key = hashlib.sha256(json.dumps(key_doc, sort_keys=True).encode())
        dst = mdir / (f"loso-{s}-{key.hexdigest()[:12]}.json" if kind == "loso" else f"all-{key.hexdigest()[:12]}.json")
        if not dst.exists():
            if on_progress:
                on_progress(f"learning model {'without subject ' + s if kind == 'loso' else 'on all demos'} "
                            f"({len(fold)} logs)")
            analyzer.learn_to(fold, dst, **{"workers": learn_workers, **cfg.learn})
        models[s] = dst
    if kind == "all":
        return {s: models["*"] for s in set(subjects.values())}
    return models


def expand_runs(cfg: CampaignConfig, out: Path,
                on_progress: Callable[[str], None] | None = None,
                learn_workers: int | None = None) -> list[RunSpec]:
    """All runs of the grid (models are learned here, once, if needed). With ``per_scenario``,
    each scenario keeps that many of its (log x fault) runs: :func:`subsample`, keyed on each
    log's provenance (:func:`subsample_identity`) and the fault."""
    shas = {p: sha256_file(p) for p in cfg.logs}
    subjects = {p: log_subject(p) for p in cfg.logs}
    identity = {str(p): subsample_identity(p, shas[p]) for p in cfg.logs} if cfg.per_scenario is not None else {}
    kinds = [cfg.model, *[m for m in cfg.compare_models if m != cfg.model]]
    models = {k: prepare_models(k, cfg, out, subjects, on_progress, learn_workers) if cfg.margins else
              {s: Path(k) for s in set(subjects.values())} for k in kinds}
    msha = {m: (sha256_file(m) if m.is_file() else "") for per in models.values() for m in per.values()}

    def base(p: Path) -> dict[str, Any]:
        s = subjects[p]
        m = models[cfg.model][s]
        extra = {Path(k).name if k not in ("loso", "all") else k: str(models[k][s]) for k in kinds[1:]}
        return {"log": str(p), "log_sha256": shas[p], "subject": s, "margins": cfg.margins,
                "model": str(m), "model_sha256": msha[m], "vision": cfg.vision,
                "model_name": cfg.model if cfg.model in ("loso", "all") else Path(cfg.model).name,
                "extra_models": extra, "extra_model_sha256": {k: msha[Path(v)] for k, v in extra.items()}}

    runs: list[RunSpec] = []
    if cfg.controls:
        runs.extend(RunSpec(scenario="none", fault=None, **base(p)) for p in cfg.logs)
    for sc in cfg.scenarios:
        cell: list[RunSpec] = []
        for p in cfg.logs:
            b = base(p)
            for seed in cfg.seeds:
                cell.extend(RunSpec(scenario=sc.name, fault=f.to_dict(), **b) for f in sc.faults(seed))
        if cfg.per_scenario is not None and len(cell) > cfg.per_scenario:
            cell = subsample(cell, cfg.per_scenario, identity)
        runs.extend(cell)
    return runs


def truth_outcome(path: Path) -> dict[str, Any]:
    """The simulator's ground truth of a log: the first failure event (type, time), if any;
    ``events``: every ``/truth/events`` event, positions in m (older mm logs converted)."""
    with LogReader(path) as r:
        evs = r.events(Topic.TRUTH_EVENTS) if r.has(Topic.TRUTH_EVENTS) else []
        has_truth = r.has(Topic.TRUTH_EVENTS)
        units = dict(r.channel(Topic.TRUTH_EVENTS).metadata) if has_truth else {}
    events = [{"start_ns": e.start_ns, "end_ns": e.end_ns, **event_si(e.metadata, units)} for e in evs]
    fails = [e for e in events if analyzer.is_failure_event(e)]
    first = min(fails, key=analyzer.failure_time) if fails else None
    return {"available": has_truth, "failure": first is not None,
            "type": analyzer.failure_type(first) if first else "",
            "t_ns": analyzer.failure_time(first) if first else None, "events": events}


def execute_run(run: dict[str, Any], out_dir: str) -> RunResult:
    """Do one run (in a worker process) and write its result file; returns the result."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    rid = run["run_id"]
    res: dict[str, Any] = {"format": RESULT_FORMAT, **run}
    try:
        src = Path(run["log"])
        logs = out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        if run["fault"] is None:
            faulty = src
            window = None
        else:
            spec = FaultSpec.from_dict(run["fault"])
            faulty = logs / f"{rid}.mcap"
            ir = inject(src, faulty, spec, overwrite=True)
            window = {"start_ns": ir.window.start_ns, "end_ns": ir.window.end_ns,
                      "subtask": ir.window.subtask_id, "subtask_name": ir.window.subtask_name,
                      "consequences": ir.consequences, "samples_changed": ir.samples_changed}
        res["faulty_log"] = str(faulty)
        res["window"] = window
        res["truth"] = truth_outcome(faulty)
        model = analyzer.load(run["model"]) if run["margins"] else None
        res["margins"] = {}
        res["annotated_log"] = ""  # the first margin's annotated log, when there is a margin
        vision_seen = None
        for i, margin in enumerate(run["margins"]):
            annotated = logs / f"{rid}.m{margin}.annotated.mcap"
            # vision does not depend on the margin: run it once, reuse its failures
            summ = analyzer.annotate(faulty, annotated, model, margin, run["vision"] and i == 0)
            if i == 0:
                vision_seen = (summ["vision_ran"], summ["vision_failures"])
            elif vision_seen is not None:
                summ["vision_ran"], summ["vision_failures"] = vision_seen
            res["margins"][margin] = summ
            if i > 0:  # keep the first margin's annotated log (plots); the rest is in the JSON
                annotated.unlink(missing_ok=True)
            else:
                res["annotated_log"] = str(annotated)
        res["by_model"] = {run.get("model_name") or "model": res["margins"]}
        for name, path in (run.get("extra_models") or {}).items():
            if not run["margins"]:
                break
            other = analyzer.load(path)
            res["by_model"][name] = {}
            for margin in run["margins"]:
                tmp = logs / f"{rid}.{name}.m{margin}.annotated.mcap"
                summ = analyzer.annotate(faulty, tmp, other, margin, False)
                tmp.unlink(missing_ok=True)
                if vision_seen is not None:
                    summ["vision_ran"], summ["vision_failures"] = vision_seen
                res["by_model"][name][margin] = summ
        res["error"] = None
    except CtxlogError as err:
        res["error"] = f"{type(err).__name__}: {err}"
    except Exception as err:  # a bug in a worker must not stop the campaign; it is recorded
        res["error"] = f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=6)}"
    res["seconds"] = time.perf_counter() - t0
    write_json_atomic(out / "runs" / f"{rid}.json", res)
    return RunResult.from_json(res)


def load_result(path: Path) -> RunResult | None:
    """A run's result file, or None when it is unreadable or of another campaign format (the run
    is then done again: its id includes the format)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(doc, dict) or doc.get("format") not in RUN_FORMATS:
        return None
    try:
        return RunResult.from_json(doc, where=str(path))
    except (InputError, KeyError, TypeError, ValueError):
        return None


@dataclass
class CampaignSummary:
    out: Path
    total: int
    done: int  # runs executed now
    skipped: int  # runs whose result already existed
    failed: list[str]  # run ids whose result has an error
    seconds: float
    run_ids: list[str] = field(default_factory=list)  # every run of the grid

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"out": str(self.out)}


def run_campaign(cfg: CampaignConfig, out: str | os.PathLike[str], *, workers: int | None = None,
                 learn_workers: int | None = None, retry_failed: bool = False, limit: int | None = None,
                 on_progress: Callable[[str], None] | None = None,
                 on_run: Callable[[RunResult], None] | None = None,
                 on_start: Callable[[int], None] | None = None) -> CampaignSummary:
    """Run every pending run of ``cfg`` into ``out`` (see the module docstring).

    ``on_progress(msg)`` gets stage messages; ``on_run(result)`` is called after each finished
    or skipped run (for a progress bar). ``limit`` caps how many runs are executed this call.
    ``workers``: the runs' processes (None: :data:`RUN_PROCESSES`); ``learn_workers``: the threads
    of the models' fits (:func:`prepare_models`; None: one per CPU).
    """
    t0 = time.perf_counter()
    workers = RUN_PROCESSES if workers is None else workers
    out = Path(out)
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{out}: cannot create the campaign directory: {err}") from None
    runs = expand_runs(cfg, out, on_progress, learn_workers)
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        unique: dict[str, RunSpec] = {}
        for r in runs:
            unique.setdefault(r.run_id, r)  # the first run of each id, in order
        runs = list(unique.values())
    write_json_atomic(out / "campaign.json", {"format": CAMPAIGN_FORMAT, "ctxlog": __version__,
                                              "runs": [r.to_dict() for r in runs]})
    if on_start:
        on_start(len(runs))
    pending: list[dict[str, Any]] = []  # RunSpec.to_dict() of each run still to do
    skipped, failed = 0, []
    for r in runs:
        prev = load_result(out / "runs" / f"{r.run_id}.json")
        if prev is not None and not (retry_failed and prev.error):
            skipped += 1
            if prev.error:
                failed.append(r.run_id)
            if on_run:
                on_run(prev)
            continue
        pending.append(r.to_dict())
    if limit is not None:
        pending = pending[:limit]
    done = 0
    if pending:
        if workers <= 1:
            for spec in pending:
                res = execute_run(spec, str(out))
                done += 1
                if res.error:
                    failed.append(res.run_id)
                if on_run:
                    on_run(res)
        else:
            with ProcessPoolExecutor(max_workers=workers) as ex:
                futs = {ex.submit(execute_run, spec, str(out)) for spec in pending}
                while futs:
                    fin, futs = wait(futs, return_when=FIRST_COMPLETED)
                    for f in fin:
                        res = f.result()
                        done += 1
                        if res.error:
                            failed.append(res.run_id)
                        if on_run:
                            on_run(res)
    return CampaignSummary(out, len(runs), done, skipped, failed, time.perf_counter() - t0,
                           [r.run_id for r in runs])


def load_results(out: str | os.PathLike[str], run_ids: Sequence[str] | None = None) -> list[RunResult]:
    """Every result file of a campaign directory (optionally only ``run_ids``), sorted by id."""
    out = Path(out)
    rdir = out / "runs"
    if not rdir.is_dir():
        raise CampaignError(f"{out}: not a campaign directory (no runs/ inside)")
    docs = [load_result(p) for p in sorted(rdir.glob("*.json"))]
    res = [d for d in docs if d is not None]
    if run_ids is not None:
        keep = set(run_ids)
        res = [d for d in res if d.run_id in keep]
    return res
