"""Run the audit: per-log pipeline, local process pool or Dask cluster, resumable via the index.

Per log (``process_log``, runs in a worker process): convert to a canonical MCAP if needed
(``converters.convert``), check it is complete (a truncated MCAP is an error with the recover
hint, or is salvaged with ``recover=True``), annotate it (``ctxlog.analysis.annotate_log``),
optionally export a Rerun review (``viewers.export_review``), read the findings back from the
annotated log and write ``findings.json``. Every output is written atomically (``.part`` then
rename), and every error is caught and returned as data: one bad log never stops the batch.

Scheduling (``run_tasks``): at most one log per worker is in flight, results stream back as
they finish, and the parent keeps only counters (findings go straight to the SQLite index).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import hashlib
import inspect
import json
import multiprocessing
import os
import signal
import socket
import time
import traceback
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from ctxlog import __version__
from ctxlog.errors import (
    EXIT_INTERNAL,
    ConversionError,
    CtxlogError,
    InputError,
    ModelError,
    OutputError,
)

from .discover import (
    MARKER,
    MCAP_FORMATS,
    Source,
    content_hash,
    discover,
    link_problem,
    safe_text,
    sha256_file,
)
from .findings import read_findings
from .index import Index

Result = dict[str, Any]


@dataclass(frozen=True)
class AuditOptions:
    """Analysis options; all but ``review`` are part of the index key (they change findings)."""

    margin: float | None = None  # constraint margin in model standard deviations (None: model's)
    vision: bool = True  # run vision-based failure detection
    recover: bool = False  # salvage truncated MCAP files instead of reporting them
    review: bool = False  # also export a Rerun .rrd per log
    risk: str | None = None  # failure-risk model (JSON from `ctxlog evaluate`): predicted failures
    risk_sha256: str = ""  # its content hash (part of the key; set by with_risk)
    vision_mode: str = "full"  # "full" (every frame) or "coarse" (coarse to fine: the same failures, ~2x faster)

    def key_json(self) -> str:
        d: dict[str, Any] = {"margin": self.margin, "vision": self.vision, "recover": self.recover}
        if self.risk:
            d["risk"] = self.risk_sha256
        if self.vision_mode != "full":  # keys of audits run before the option existed stay valid
            d["vision_mode"] = self.vision_mode
        return json.dumps(d, sort_keys=True)

    def with_risk(self, path: str | os.PathLike[str] | None) -> AuditOptions:
        """These options with the failure-risk model ``path`` (checked to load)."""
        if path is None:
            return self
        from ctxlog.analysis.risk import FailureRisk

        FailureRisk.load(path)  # a bad file fails here, before any log is processed
        return replace(self, risk=str(Path(path).resolve()), risk_sha256=sha256_file(Path(path)).hexdigest())


@dataclass(frozen=True)
class AuditTask:
    """One log to audit: what a worker process (or a Dask worker) needs, and nothing else."""

    key: str  # index key: input content hash + model hash + options
    input_hash: str
    name: str  # the source's name inside the archive
    format: str  # discover's format name (mcap, raven-csv, rosbag1, ...)
    paths: tuple[str, ...]  # absolute; the primary path first
    out_dir: str
    model_path: str
    model_hash: str
    options: AuditOptions

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "paths": list(self.paths)}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> AuditTask:
        """A task from its JSON object; options missing from older tasks take their defaults."""
        known = AuditOptions.__dataclass_fields__
        opts = AuditOptions(**{k: v for k, v in (doc.get("options") or {}).items() if k in known})
        return cls(str(doc["key"]), str(doc.get("input_hash", "")), str(doc["name"]), str(doc["format"]),
                   tuple(str(p) for p in doc["paths"]), str(doc["out_dir"]), str(doc["model_path"]),
                   str(doc["model_hash"]), opts)


LogFn = Callable[[AuditTask], Result]


def result_key(input_hash: str, model_hash: str, options: AuditOptions,
               version: str = __version__) -> str:
    """The index key: sha256 of input content hash, model hash, ctxlog version and options."""
    return hashlib.sha256("\n".join([input_hash, model_hash, version, options.key_json()])
                          .encode()).hexdigest()


# -- the per-log pipeline (worker side) ----------------------------------------------------------

_LOCKED: set[str] = set()  # output directories this process is auditing
_MODELS: dict[str, Any] = {}  # per worker process: model hash -> loaded model


def error_class(err: BaseException) -> str:
    """A stable class name for an error (stored in the index, shown in the report)."""
    from ctxlog.log import TruncatedLogError

    if isinstance(err, TruncatedLogError):
        return "truncated"
    if isinstance(err, ModelError):
        return "model"
    if isinstance(err, ConversionError):
        return "conversion"
    if isinstance(err, InputError):
        return "input"
    if isinstance(err, OutputError):
        return "output"
    if isinstance(err, CtxlogError):
        return "input"
    return "internal"


def _accepted(fn: Callable[..., Any], **kwargs: Any) -> dict[str, Any]:
    """The keyword arguments ``fn`` accepts (so optional features degrade gracefully)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return kwargs
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return kwargs
    return {k: v for k, v in kwargs.items() if k in params}


def _summary_dict(obj: Any) -> dict[str, Any]:
    if obj is None:
        return {}
    if hasattr(obj, "to_dict"):
        d = obj.to_dict()
    elif hasattr(obj, "__dataclass_fields__"):
        d = asdict(obj)
    elif isinstance(obj, dict):
        d = obj
    else:
        return {"repr": repr(obj)[:500]}
    return json.loads(json.dumps(d, default=str))


def _is_canonical(path: Path) -> bool:
    from ctxlog.log import LogReader

    with LogReader(path) as r:
        return r.header()[0] == "ctxlog"


def canonical_input(task: AuditTask, out: Path, convert: Callable[..., Any] | None = None
                    ) -> tuple[Path, list[dict[str, Any]], dict[str, Any]]:
    """A canonical MCAP for the task's source: (path, extra quality problems, conversion report)."""
    from ctxlog.log import check_mcap, damage_found, recover

    paths = [Path(p) for p in task.paths]
    fmt = task.format
    quality: list[dict[str, Any]] = []
    for p in paths:
        why = link_problem(p)
        if why is not None:
            raise InputError(f"{safe_text(str(p))}: {why}; nothing to audit")
    if fmt == "unknown":
        _unknown(paths[0])
    if fmt in MCAP_FORMATS and len(paths) == 1 and paths[0].is_file():
        src = paths[0]
        if not task.options.recover:
            check_mcap(src)  # truncated: exit 4; damaged chunks: the analysis refuses them (exit 3)
        elif damage_found(src) is not None:
            truncated = True
            try:
                check_mcap(src)
                truncated = False
            except InputError:
                pass
            dst = out / "recovered.mcap"
            rep = recover(src, dst, overwrite=True)
            what = "truncated MCAP" if truncated else "damaged MCAP"
            lost = (f"; {rep.lost_messages} messages lost in damaged chunks ("
                    + ", ".join(f"{t}: {n}" for t, n in sorted(rep.lost_per_topic().items())) + ")"
                    if rep.lost else "")
            quality.append({"kind": "truncated" if truncated else "damaged", "topic": "",
                            "detail": f"{what} recovered: {rep.messages} messages from "
                                      f"{rep.chunks} complete chunks ({rep.bad_chunks} corrupt "
                                      f"skipped){lost}; {rep.reason}"})
            src = dst
        if _is_canonical(src):
            return src, quality, {}
    conv: Callable[..., Any]
    if convert is not None:
        conv = convert
    else:
        from converters.api import convert as api_convert

        conv = api_convert
    dst = out / "converted.mcap"
    # several files only for ROS bags; a Raven CSV finds its video siblings, a JIGSAWS trial
    # its transcription and video, from the primary path
    src_arg: Any = paths if fmt in ("rosbag", "rosbag1") and len(paths) > 1 else paths[0]
    conv_rep = conv(src_arg, dst, **_accepted(conv, force=True))
    return dst, quality, _summary_dict(conv_rep)


def _unknown(path: Path) -> None:
    """Raise the error of a file no converter recognised (what it looks like, what was expected)."""
    name = safe_text(str(path))
    if path.is_dir():
        try:
            next(os.scandir(path), None)
        except OSError as err:
            raise InputError(f"{name}: the folder cannot be read ({err.strerror or err})") from None
        raise InputError(f"{name}: a folder that holds no recognised recording")
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError as err:
        raise InputError(f"{name}: cannot be read ({err.strerror or err})") from None
    if not head:
        raise InputError(f"{name}: empty file, expected a log")
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise InputError(f"{name}: UTF-16 text; the converters read UTF-8 (with or without a BOM): "
                         f"save it as UTF-8")
    raise ConversionError(f"{name}: format not recognised (expected a canonical MCAP, a ROS bag, a Raven "
                          f"rostopic CSV with %time and field.* columns, a JIGSAWS trial or a COMPASS CSV)")


def _model(task: AuditTask) -> Any:
    from ctxlog.analysis import load_model

    h = task.model_hash
    if h not in _MODELS:
        _MODELS.clear()
        _MODELS[h] = load_model(task.model_path)
    return _MODELS[h]


def default_annotate(src: Path, dst: Path, task: AuditTask) -> Any:
    """Annotate with the real analyzer (``ctxlog.analysis.annotate_log``)."""
    from ctxlog.analysis import annotate_log

    opts = task.options
    return annotate_log(src, dst, _model(task), margin=opts.margin, vision=opts.vision,
                        vision_mode=opts.vision_mode, overwrite=True, risk=opts.risk or None)


def default_export(src: Path, dst: Path, task: AuditTask) -> Any:
    """Export the Rerun review (``viewers.export_review``)."""
    from viewers.review import export_review

    return export_review(src, dst, **_accepted(export_review, overwrite=True,
                                               recording_id=Path(task.name).stem))


def process_log(task: AuditTask, *, annotate: Callable[[Path, Path, AuditTask], Any] | None = None,
                export: Callable[[Path, Path, AuditTask], Any] | None = None,
                convert: Callable[..., Any] | None = None) -> Result:
    """Audit one log; never raises for a bad log (the error comes back in the result).

    Returns a dict: ``key``, ``status`` (done/error), ``seconds``, ``worker``, ``out_dir``,
    ``annotated``, ``review``, ``findings_json``, ``findings`` (``Findings.to_dict()``) or
    ``error``, ``error_class``, ``exit_code``.
    """
    t0 = time.perf_counter()
    out = Path(task.out_dir)
    res: Result = {"key": task.key, "name": task.name, "status": "error",
                   "worker": f"{socket.gethostname()}:{os.getpid()}", "out_dir": str(out)}
    try:
        out.mkdir(parents=True, exist_ok=True)
        src, extra_q, conv_rep = canonical_input(task, out, convert)
        annotated = out / "annotated.mcap"
        summary = (annotate or default_annotate)(src, annotated, task)
        ann = _summary_dict(summary)
        for heavy in ("violations", "failures", "times_to_react", "subtasks"):  # in the log
            if isinstance(ann.get(heavy), list | dict):
                v = ann.pop(heavy)
                ann[f"n_{heavy}"] = ({k: len(x) for k, x in v.items()} if isinstance(v, dict)
                                     else len(v))
        f = read_findings(annotated, source=task.name, fmt=task.format, annotation=ann)
        if extra_q:  # this audit's recovery says it already (the recovered log's ctxlog.damage record)
            f.quality = [q for q in f.quality if not str(q.get("detail", "")).startswith("recovered from")]
        f.quality = extra_q + f.quality
        if conv_rep:
            f.annotation["conversion"] = conv_rep
        f.outputs = {"annotated": str(annotated)}
        if task.options.review:
            rrd = out / "review.rrd"
            try:
                (export or default_export)(annotated, rrd, task)
                f.outputs["review"] = str(rrd)
                res["review"] = str(rrd)
            except Exception as err:  # the findings stand without the review file
                f.annotation["review_error"] = f"{type(err).__name__}: {err}"
        fj = out / "findings.json"
        f.outputs["findings"] = str(fj)
        f.write(fj)
        res.update(status="done", annotated=str(annotated), findings_json=str(fj),
                   findings=f.to_dict())
    except Exception as err:  # one bad log must not stop the batch
        cls = error_class(err)
        res.update(error=safe_text(str(err) if isinstance(err, CtxlogError) else f"{type(err).__name__}: {err}"),
                   error_class=cls,
                   exit_code=getattr(err, "exit_code", EXIT_INTERNAL) if cls != "internal"
                   else EXIT_INTERNAL)
        if cls == "internal":
            res["traceback"] = traceback.format_exc(limit=8)
    res["seconds"] = round(time.perf_counter() - t0, 4)
    return res


# -- scheduling ----------------------------------------------------------------------------------


def _worker_init() -> None:
    """Worker processes ignore Ctrl-C (the parent stops them) and die with the parent (Linux)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: a killed parent leaves no orphans
    except (OSError, AttributeError):
        pass


def remove_partial_outputs(out_dirs: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Delete what a stopped worker leaves half written in its logs' output directories: the
    ``*.part`` files of atomic writes and the hidden ``.NAME.replaced-*`` links LogWriter holds
    while it replaces a file. Returns the paths removed."""
    gone = []
    for d in out_dirs:
        root = Path(d)
        if not root.is_dir():
            continue
        for p in [*root.rglob("*.part"), *root.rglob(".*.replaced-*")]:
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                gone.append(p)
    return gone


def _crash_result(task: AuditTask, why: str) -> Result:
    return {"key": task.key, "name": task.name, "status": "error", "error_class": "crash",
            "exit_code": EXIT_INTERNAL, "out_dir": task.out_dir, "seconds": None,
            "error": f"the worker process died while auditing this log ({why})"}


def run_local(tasks: Iterable[AuditTask], fn: LogFn, workers: int) -> Iterator[Result]:
    """Run ``fn`` over tasks in a process pool, ``workers`` logs in flight at most.

    A worker that dies (segfault, OOM kill) breaks the pool: the pool is rebuilt and the logs that
    were in flight are retried one at a time; a log that kills a worker twice is reported as a
    ``crash`` error and the audit goes on.
    """
    it = iter(tasks)
    suspects: collections.deque[AuditTask] = collections.deque()
    strikes: dict[str, int] = {}
    pool: ProcessPoolExecutor | None = None
    inflight: dict[Future[Result], AuditTask] = {}
    exhausted = rebuild = False
    try:
        while True:
            if pool is None:
                pool = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
            limit = 1 if suspects else workers
            while len(inflight) < limit:
                if suspects:
                    if inflight:
                        break
                    task = suspects.popleft()
                elif not exhausted:
                    nxt = next(it, None)
                    if nxt is None:
                        exhausted = True
                        break
                    task = nxt
                else:
                    break
                try:
                    inflight[pool.submit(fn, task)] = task
                except BrokenProcessPool:  # a worker died since the last wait: rebuild first
                    suspects.appendleft(task)
                    rebuild = True
                    break
            if not inflight:
                if rebuild:
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool, rebuild = None, False
                if exhausted and not suspects:
                    return
                continue
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                task = inflight.pop(fut)
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    broken = True
                    strikes[task.key] = strikes.get(task.key, 0) + 1
                    if strikes[task.key] >= 2:
                        yield _crash_result(task, "it was the only log in flight, twice")
                    else:
                        suspects.append(task)
                except Exception as err:  # e.g. an unpicklable result
                    yield {**_crash_result(task, f"{type(err).__name__}: {err}"),
                           "error_class": "internal"}
            if broken:
                for fut, task in list(inflight.items()):
                    strikes[task.key] = strikes.get(task.key, 0) + 1
                    suspects.append(task)
                    inflight.pop(fut)
                pool.shutdown(wait=True, cancel_futures=True)
                pool, rebuild = None, False
    finally:
        if pool is not None:
            # the pool's workers are this process's only children while it runs (public API, not
            # the pool's private process table)
            procs = multiprocessing.active_children()
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # Ctrl-C / error in the parent: stop the work now, rows stay 'started'
                if p.is_alive():
                    p.terminate()
            for p in procs:  # gone before their half-written outputs are removed
                p.join(timeout=10)
                if p.is_alive():
                    p.kill()
                    p.join()
        remove_partial_outputs(t.out_dir for t in inflight.values())


def run_dask(tasks: Iterable[AuditTask], fn: LogFn, scheduler: Any) -> Iterator[Result]:
    """Run ``fn`` over tasks on a Dask distributed cluster (address ``tcp://HOST:PORT`` or a
    ``Client``); as many logs in flight as the cluster has worker threads.

    The workers must see the archive and the output directory at the same paths (shared disk).
    """
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        from ..errors import InputError

        raise InputError("--scheduler runs the audit on a Dask cluster, and Dask is not installed: "
                         'pip install "ctxlog[dask]"') from None

    own = not hasattr(scheduler, "submit")
    client = Client(scheduler, set_as_default=False) if own else scheduler
    try:
        slots = max(1, sum(w.get("nthreads", 1) for w in
                           client.scheduler_info().get("workers", {}).values()))
        it = iter(tasks)
        ac = as_completed(loop=client.loop)
        owner: dict[Any, AuditTask] = {}  # by Future.key (the str given to submit; dask types it Key)

        def submit() -> bool:
            task = next(it, None)
            if task is None:
                return False
            fut = client.submit(fn, task, pure=False, key=f"ctxlog-audit-{task.key[:16]}-"
                                                          f"{time.monotonic_ns()}")
            owner[fut.key] = task
            ac.add(fut)
            return True

        for _ in range(slots):
            if not submit():
                break
        for fut in ac:
            task = owner.pop(fut.key)
            try:
                res = fut.result()
            except Exception as err:  # KilledWorker, lost connection, ...
                res = {**_crash_result(task, f"{type(err).__name__}: {err}")}
            fut.release()
            yield res
            submit()
    finally:
        if own:
            client.close()


def run_tasks(tasks: Iterable[AuditTask], fn: LogFn = process_log, *, workers: int = 1,
              scheduler: Any = None) -> Generator[Result, None, None]:
    """Dispatch to the Dask cluster when ``scheduler`` is given, else a local process pool."""
    if scheduler is not None:
        yield from run_dask(tasks, fn, scheduler)
    else:
        yield from run_local(tasks, fn, max(1, int(workers)))


# -- the audit -----------------------------------------------------------------------------------


@dataclass
class Plan:
    """What a run will do: tasks to run, and how many sources are already up to date."""

    sources: int = 0
    todo: list[AuditTask] = field(default_factory=list)
    skipped: int = 0
    duplicates: int = 0


@dataclass
class AuditSummary:
    """Counters of one run (the findings are in the index and the report)."""

    run_id: int
    out_dir: str
    sources: int
    processed: int
    skipped: int
    errors: int
    findings: int  # logs with failures, violations, or that could not be audited
    wall_s: float
    report: dict[str, str] = field(default_factory=dict)
    status: str = "done"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _safe_name(name: str) -> str:
    s = "".join(c if c.isalnum() or c in "-_." else "_" for c in name.replace("/", "__"))
    return s[:80] or "log"


def model_hash(path: str | os.PathLike[str]) -> str:
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"{p}: no such model file (expected a JSON model written by `ctxlog learn`)")
    return sha256_file(p).hexdigest()


class Audit:
    """One audit run over an archive. ``plan()``, then iterate ``execute()``, then ``finish()``.

    Args:
        archive: directory (searched recursively) or one log.
        model: model JSON (``ctxlog learn``).
        out_dir: output directory (index, report, per-log outputs); skipped by discovery.
        options: analysis options.
        workers: local worker processes (default: CPU count).
        scheduler: Dask scheduler address or Client (then ``workers`` is ignored).
        retry_errors: redo logs whose earlier error came from their content.
        force: redo every log.
        log_fn: the per-log function (default ``process_log``; tests plug in smaller ones).
        validate_model: load the model once in the parent to fail early on a bad file.
    """

    def __init__(self, archive: str | os.PathLike[str], model: str | os.PathLike[str],
                 out_dir: str | os.PathLike[str], *, options: AuditOptions | None = None,
                 workers: int | None = None, scheduler: Any = None, retry_errors: bool = False,
                 force: bool = False, log_fn: LogFn = process_log,
                 validate_model: bool = True) -> None:
        self.archive = Path(archive)
        self.model = Path(model)
        self.out = Path(out_dir)
        self.options = options or AuditOptions()
        if not workers and scheduler is None:  # a scheduler's cluster has its own workers
            # imported here, as the analyzer is: ctxlog.analysis imports it
            from ctxlog.analysis.threads import cpu_count

            workers = cpu_count()  # the affinity mask and the cgroup CPU quota, as the analysis counts
        self.workers = int(workers or 1)
        self.scheduler = scheduler
        self.retry_errors = retry_errors
        self.force = force
        self.log_fn = log_fn
        self.validate_model = validate_model
        self.index: Index | None = None
        self.run_id = 0
        self.counts = collections.Counter[str]()
        self._t0 = 0.0

    def plan(self, on_source: Callable[[Source], None] | None = None) -> Plan:
        if not self.archive.exists():
            raise InputError(f"{self.archive}: no such archive directory or file")
        mh = model_hash(self.model)
        if self.validate_model:
            from ctxlog.analysis import load_model

            load_model(self.model)  # raises ModelError on a bad file, before any work
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / MARKER).write_text("ctxlog audit output; discovery skips this directory\n")
        except OSError as err:
            raise OutputError(f"{self.out}: cannot create the output directory: {err}") from err
        self._lock()
        try:
            return self._plan(mh, on_source)
        except BaseException:
            self._unlock()
            raise

    def _plan(self, mh: str, on_source: Callable[[Source], None] | None) -> Plan:
        self._t0 = time.perf_counter()
        self.index = Index(self.out / "audit.sqlite")
        sched = self.scheduler if isinstance(self.scheduler, str) or self.scheduler is None \
            else "dask-client"
        self.run_id = self.index.start_run(
            archive=str(self.archive.resolve()), model_path=str(self.model.resolve()),
            model_hash=mh, ctxlog_version=__version__, options=self.options.key_json(),
            workers=None if self.scheduler else self.workers, scheduler=sched)
        plan = Plan()
        seen: set[str] = set()
        for s in discover(self.archive, exclude=[self.out]):
            plan.sources += 1
            if on_source is not None:
                on_source(s)
            sig = safe_text(s.stat_signature())
            ident = safe_text("\n".join(os.path.abspath(p) for p in s.paths))  # where it was found
            h = self.index.cached_hash(ident, sig) or content_hash(s)
            key = result_key(h, mh, self.options)
            self.index.upsert_source(path=ident, name=s.name, fmt=s.format, input_hash=h,
                                     size_bytes=s.size_bytes(), signature=sig, key=key,
                                     run_id=self.run_id)
            if key in seen:
                plan.duplicates += 1  # same bytes twice in the archive: audited once
                continue
            seen.add(key)
            redo = self.force or self.index.needs_work(key, retry_errors=self.retry_errors)
            if not redo and self.options.review:
                row = next(self.index.rows("SELECT review FROM results WHERE key = ?", (key,)))
                st, _ = self.index.status(key)
                redo = st == "done" and not (row["review"] and Path(row["review"]).exists())
            if not redo:
                plan.skipped += 1
                continue
            plan.todo.append(AuditTask(
                key, h, s.name, s.format,
                tuple(os.path.abspath(p) for p in s.paths),  # links are followed on open
                str((self.out / "logs" / f"{_safe_name(s.name)}-{key[:12]}").resolve()),
                str(self.model.resolve()), mh, self.options))
        self.counts["skipped"] = plan.skipped
        self.counts["sources"] = plan.sources
        return plan

    def _lock(self) -> None:
        """One audit per output directory at a time (a lock held until the run ends)."""
        import fcntl

        me = str(self.out.resolve())
        fh = open(self.out / "audit.lock", "w")  # noqa: SIM115 - held for the run
        self._lock_fh: TextIO | None = fh
        try:
            if me in _LOCKED:  # POSIX locks do not conflict within one process
                raise OSError
            # a POSIX record lock: not inherited by forked workers, released when this process dies
            fcntl.lockf(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            _LOCKED.add(me)
        except OSError:
            fh.close()
            self._lock_fh = None
            raise OutputError(f"{self.out}: another `ctxlog audit` is writing to this directory "
                              f"(audit.lock is held); wait for it or choose another --out") from None

    def _unlock(self) -> None:
        fh = getattr(self, "_lock_fh", None)
        if fh is not None and not fh.closed:
            fh.close()
            _LOCKED.discard(str(self.out.resolve()))

    def _handout(self, tasks: list[AuditTask]) -> Iterator[AuditTask]:
        assert self.index is not None
        for t in tasks:  # marked 'started' only when a worker is about to get it
            self.index.mark_started(t.key, run_id=self.run_id, input_hash=t.input_hash,
                                    model_hash=t.model_hash, ctxlog_version=__version__,
                                    options=self.options.key_json(), source=t.name,
                                    format=t.format, out_dir=t.out_dir)
            yield t

    def execute(self, plan: Plan) -> Generator[Result, None, None]:
        """Run the tasks; yields each log's result as it finishes (already in the index)."""
        assert self.index is not None
        status = "interrupted"
        results = run_tasks(self._handout(plan.todo), self.log_fn, workers=self.workers,
                            scheduler=self.scheduler)
        try:
            for res in results:
                self.index.record(res["key"], res)
                self.counts["processed"] += 1
                if res["status"] == "error":
                    self.counts["errors"] += 1
                yield res
            status = "done"
        finally:
            results.close()  # an interrupted run stops its workers and removes their partial outputs now
            if status != "done":
                self._unlock()
                self.index.finish_run(self.run_id, status=status,
                                      wall_s=time.perf_counter() - self._t0,
                                      n_sources=self.counts["sources"],
                                      n_processed=self.counts["processed"],
                                      n_skipped=self.counts["skipped"],
                                      n_errors=self.counts["errors"])

    def finish(self, *, report: bool = True) -> AuditSummary:
        """Close the run in the index and write the report (HTML, Markdown, CSV, plots)."""
        assert self.index is not None
        wall = time.perf_counter() - self._t0
        self.index.finish_run(self.run_id, status="done", wall_s=wall,
                              n_sources=self.counts["sources"], n_processed=self.counts["processed"],
                              n_skipped=self.counts["skipped"], n_errors=self.counts["errors"])
        n_find = next(self.index.rows(
            "SELECT COUNT(*) AS n FROM v_logs WHERE status = 'error' OR n_failures > 0 "
            "OR n_violations > 0"))["n"]
        files: dict[str, str] = {}
        if report:
            from .report import write_report

            files = {k: str(v) for k, v in write_report(self.index, self.out).items()}
        summary = AuditSummary(self.run_id, str(self.out), self.counts["sources"],
                               self.counts["processed"], self.counts["skipped"],
                               self.counts["errors"], int(n_find), round(wall, 3), files)
        self.index.close()
        self.index = None
        self._unlock()
        return summary


def run_audit(archive: str | os.PathLike[str], model: str | os.PathLike[str],
              out_dir: str | os.PathLike[str], **kwargs: Any) -> AuditSummary:
    """Plan, execute and report in one call (no progress bar)."""
    report = kwargs.pop("report", True)
    a = Audit(archive, model, out_dir, **kwargs)
    plan = a.plan()
    for _ in a.execute(plan):
        pass
    return a.finish(report=report)


def with_stages(annotate: Callable[[Path, Path, AuditTask], Any] | None = None,
                export: Callable[[Path, Path, AuditTask], Any] | None = None,
                convert: Callable[..., Any] | None = None) -> LogFn:
    """``process_log`` with some stages replaced (picklable if the stages are module functions)."""
    return functools.partial(process_log, annotate=annotate, export=export, convert=convert)
