"""Fuzz suite (issue 14): damaged MCAP logs, Raven CSVs and model files against the contract of
docs/damaged-input.md.

For every mutated input and command: the exit code is in {0, 3, 4, 5}; nothing prints a
traceback or an "internal error"; no ``.part`` file is left and a failed command writes no output;
the input is unchanged; and a command that exits 0 on damaged data reports exactly what it
reports on the intact data (never a different finding).

Profiles: ``ci`` (default, a few hundred cases, fast enough for ``make test``) and ``long``
(``CTXLOG_FUZZ=long``, used by ``make fuzz``). With ``CTXLOG_FUZZ_STATS=FILE`` the outcome
counts per target are written to FILE as JSON (the figures in docs/damaged-input.md).
"""

from __future__ import annotations

import atexit
import collections
import hashlib
import json
import os
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import CtxlogError
from ctxlog.log import LogReader

from ..converters.fixtures import raven_state, write_raven_csv
from . import mutate

PROFILE = os.environ.get("CTXLOG_FUZZ", "ci")
_COMMON = dict(deadline=None, derandomize=PROFILE == "ci", database=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.function_scoped_fixture])
# examples per target: (ci, long)
_N = {"reader": (150, 3000), "cli": (12, 300), "annotate": (6, 120), "csv": (40, 800), "model": (30, 400)}


def examples(target: str) -> Any:
    ci, long = _N[target]
    return settings(max_examples=long if PROFILE == "long" else ci, **_COMMON)


OK_EXITS = {0, 3, 4, 5}
STATS: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
runner = CliRunner()


def _dump_stats() -> None:
    out = os.environ.get("CTXLOG_FUZZ_STATS")
    if out and STATS:
        Path(out).write_text(json.dumps({k: dict(v) for k, v in sorted(STATS.items())}, indent=1) + "\n")


atexit.register(_dump_stats)


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def check_cli(res: Any, out: Path | None, workdir: Path) -> None:
    """The part of the contract every command shares."""
    text = res.output + (res.stderr if res.stderr_bytes is not None else "")
    assert res.exit_code in OK_EXITS, (res.exit_code, text[-2000:])
    assert "Traceback" not in text and "internal error" not in text, text[-2000:]
    assert not list(workdir.rglob("*.part")), sorted(workdir.rglob("*.part"))
    if out is not None and res.exit_code != 0:
        assert not out.exists(), f"{out} written by a failed command"


# -- MCAP mutations -------------------------------------------------------------------------------

def _regions(path: Path) -> dict[str, tuple[int, int]]:
    """Byte ranges of a log: header, chunk data, message indexes, summary, footer."""
    size = path.stat().st_size
    buf = path.read_bytes()
    summary_start = struct.unpack_from("<Q", buf, size - 8 - 29 + 9)[0]
    cs = mutate.chunks(path)
    first, last = cs[0], cs[-1]
    return {"header": (0, first.offset), "chunk": (first.offset, last.offset + last.length),
            "summary": (summary_start, size - 8 - 29), "footer": (size - 8 - 29, size)}


@st.composite
def mcap_damage(draw: Any, regions: dict[str, tuple[int, int]], chunk_list: list[mutate.ChunkAt],
                size: int) -> tuple[str, Any]:
    kind = draw(st.sampled_from(["truncate", "flip", "overwrite", "crc", "length"]))
    if kind == "truncate":
        return kind, draw(st.integers(0, size - 1))
    if kind == "crc":
        c = draw(st.sampled_from(chunk_list))
        return kind, (c.crc_at, draw(st.binary(min_size=4, max_size=4)))
    if kind == "length":  # a record length field made huge or off by some bytes
        c = draw(st.sampled_from(chunk_list))
        return kind, (c.offset + 1, draw(st.sampled_from([1 << 60, 1 << 33, 0])) or draw(st.integers(1, 64)))
    region = draw(st.sampled_from(sorted(regions)))
    lo, hi = regions[region]
    at = draw(st.integers(lo, max(lo, hi - 1)))
    if kind == "flip":
        return f"flip-{region}", (at, draw(st.integers(1, 255)))
    return f"overwrite-{region}", (at, draw(st.binary(min_size=1, max_size=64)))


def apply_damage(src: Path, dst: Path, damage: tuple[str, Any]) -> None:
    kind, arg = damage
    buf = bytearray(src.read_bytes())
    if kind == "truncate":
        buf = buf[:arg]
    elif kind == "crc":
        at, b = arg
        buf[at:at + 4] = b
    elif kind == "length":
        at, v = arg
        buf[at:at + 8] = struct.pack("<Q", v)
    elif kind.startswith("flip"):
        at, mask = arg
        buf[at] ^= mask
    else:
        at, b = arg
        buf[at:at + len(b)] = b[:max(0, len(buf) - at)]
    dst.write_bytes(bytes(buf))


def _kin_of(path: Path) -> dict[str, Any]:
    with LogReader(path) as r:
        out: dict[str, Any] = {t: r.kinematics(t) for t in r.kinematics_topics()}
        for t in r.topics_with_schema("ctxlog.Label"):
            lb = r.labels(t)
            out[t] = (lb.t_ns.tolist(), lb.ids.tolist())
        return out


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if set(a) != set(b):
        return False
    for k, x in a.items():
        y = b[k]
        if isinstance(x, tuple):
            if x != y:
                return False
            continue
        if not np.array_equal(x.t_ns, y.t_ns):
            return False
        for f in ("position", "orientation", "grasper_angle", "joint_positions", "position_desired"):
            u, v = getattr(x, f, None), getattr(y, f, None)
            if (u is None) != (v is None) or (u is not None and not np.array_equal(u, v, equal_nan=True)):
                return False
    return True


@pytest.fixture(scope="module")
def base_log(f1_small: Path) -> tuple[Path, dict[str, tuple[int, int]], list[mutate.ChunkAt], dict[str, Any]]:
    return f1_small, _regions(f1_small), mutate.chunks(f1_small), _kin_of(f1_small)


def test_fuzz_reader_never_returns_different_data(base_log) -> None:  # type: ignore[no-untyped-def]
    src, regions, chunk_list, truth = base_log
    size = src.stat().st_size
    work = Path(tempfile.mkdtemp(prefix="ctxlog-fuzz-"))

    @examples("reader")
    @given(mcap_damage(regions, chunk_list, size))
    def run(damage: tuple[str, Any]) -> None:
        bad = work / "bad.mcap"
        apply_damage(src, bad, damage)
        try:
            got = _kin_of(bad)
        except CtxlogError as err:
            STATS["reader"][f"{damage[0]}: refused (exit {err.exit_code})"] += 1
            assert err.exit_code in OK_EXITS
            assert str(bad) in str(err)
            return
        STATS["reader"][f"{damage[0]}: same data"] += 1
        assert _same(got, truth), f"{damage}: the reader returned different data without an error"

    try:
        run()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def test_fuzz_info_and_recover_keep_the_contract(base_log) -> None:  # type: ignore[no-untyped-def]
    src, regions, chunk_list, _ = base_log
    size = src.stat().st_size
    work = Path(tempfile.mkdtemp(prefix="ctxlog-fuzz-"))

    @examples("cli")
    @given(mcap_damage(regions, chunk_list, size))
    def run(damage: tuple[str, Any]) -> None:
        for p in work.iterdir():
            p.unlink()
        bad = work / "bad.mcap"
        apply_damage(src, bad, damage)
        before = sha(bad)
        for cmd, out in ((["info", "--json", str(bad)], None), (["info", str(bad)], None),
                         (["recover", str(bad), str(work / "rec.mcap")], work / "rec.mcap")):
            res = runner.invoke(app, cmd)
            check_cli(res, out, work)
            STATS[f"{cmd[0]}"][f"{damage[0]}: exit {res.exit_code}"] += 1
            if cmd[0] == "recover" and res.exit_code == 0:
                with LogReader(work / "rec.mcap") as r:  # what recover writes is itself intact
                    assert not r.verify_chunks().damaged
        assert sha(bad) == before

    try:
        run()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _findings(doc: dict[str, Any]) -> Any:
    return ([(v["decoding"], v["arm"], v["parameter"], v["start_ns"], v["end_ns"]) for v in doc["violations"]],
            doc["subtasks"])


def test_fuzz_annotate_never_reports_a_different_finding(base_log, model_file: Path) -> None:  # type: ignore[no-untyped-def]
    src, regions, chunk_list, _ = base_log
    size = src.stat().st_size
    work = Path(tempfile.mkdtemp(prefix="ctxlog-fuzz-"))
    base = runner.invoke(app, ["annotate", str(src), "-m", str(model_file), "-o", str(work / "base.mcap"),
                               "--no-vision", "--json"])
    assert base.exit_code == 0, base.output
    truth = _findings(json.loads(base.stdout))
    # damage where annotate reads: the kinematics and label chunks, their indexes, the summary
    chunk_list = [c for c in chunk_list if any(t.startswith(("/kinematics", "/labels")) for t in c.topics)]

    @examples("annotate")
    @given(mcap_damage(regions, chunk_list, size))
    def run(damage: tuple[str, Any]) -> None:
        for p in work.iterdir():
            if p.name != "base.mcap":
                p.unlink()
        bad, out = work / "bad.mcap", work / "out.mcap"
        apply_damage(src, bad, damage)
        before = sha(bad)
        res = runner.invoke(app, ["annotate", str(bad), "-m", str(model_file), "-o", str(out), "--no-vision",
                                  "--json"])
        check_cli(res, out, work)
        STATS["annotate"][f"{damage[0]}: exit {res.exit_code}"] += 1
        if res.exit_code == 0:
            assert _findings(json.loads(res.stdout)) == truth, f"{damage}: a different finding with exit 0"
        assert sha(bad) == before

    try:
        run()
    finally:
        shutil.rmtree(work, ignore_errors=True)


# -- CSV mutations --------------------------------------------------------------------------------

CELLS = st.one_of(st.sampled_from(["inf", "-inf", "nan", "NaN", "1e308", "-1e308", "", "abc", "-5", "0",
                                   "1e400", "0x10", "١٢٣", "9" * 40, "1,2", '"', "\x00"]),
                  st.text(max_size=12), st.floats(allow_nan=True, allow_infinity=True).map(repr))


@st.composite
def csv_damage(draw: Any, n_lines: int, n_cols: int) -> list[tuple[str, Any]]:
    edits = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["cell", "cell", "cell", "truncate", "drop-line", "dup-line", "bytes", "bom"]))
        if kind == "cell":
            edits.append((kind, (draw(st.integers(1, n_lines - 1)), draw(st.integers(0, n_cols - 1)), draw(CELLS))))
        elif kind == "bytes":
            edits.append((kind, (draw(st.integers(0, 2000)), draw(st.binary(min_size=1, max_size=8)))))
        elif kind == "truncate":
            edits.append((kind, draw(st.floats(0.0, 1.0))))
        elif kind == "bom":
            edits.append((kind, draw(st.sampled_from(["utf-8-sig", "utf-16"]))))
        else:
            edits.append((kind, draw(st.integers(1, n_lines - 1))))
    return edits


def apply_csv(text: str, edits: list[tuple[str, Any]]) -> bytes:
    lines = text.split("\n")
    tail: list[tuple[str, Any]] = []
    for kind, arg in edits:
        if kind == "cell":
            ln, col, val = arg
            if ln < len(lines):
                row = lines[ln].split(",")
                row[col % len(row)] = val
                lines[ln] = ",".join(row)
        elif kind == "drop-line" and arg < len(lines):
            del lines[arg]
        elif kind == "dup-line" and arg < len(lines):
            lines.insert(arg, lines[arg])
        else:
            tail.append((kind, arg))
    data = "\n".join(lines).encode("utf-8", "surrogatepass")
    for kind, arg in tail:
        if kind == "truncate":
            data = data[:int(len(data) * arg)]
        elif kind == "bytes":
            at, b = arg
            data = data[:at] + b + data[at + len(b):]
        elif kind == "bom":
            data = data.decode("utf-8", "replace").encode(arg)
    return data


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")  # no "Exception ignored" either
@pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")
def test_fuzz_raven_csv_conversion(tmp_path_factory: pytest.TempPathFactory) -> None:
    base_dir = tmp_path_factory.mktemp("csv")
    text = write_raven_csv(base_dir / "base.csv", raven_state(300)).read_text()
    n_lines, n_cols = text.count("\n"), text.split("\n", 1)[0].count(",") + 1
    work = Path(tempfile.mkdtemp(prefix="ctxlog-fuzz-"))

    @examples("csv")
    @given(csv_damage(n_lines, n_cols), st.booleans())
    def run(edits: list[tuple[str, Any]], strict: bool) -> None:
        for p in work.iterdir():
            p.unlink()
        src, out = work / "run.csv", work / "run.mcap"
        src.write_bytes(apply_csv(text, edits))
        before = sha(src)
        res = runner.invoke(app, ["convert", str(src), "-o", str(out), *(["--strict"] if strict else [])])
        check_cli(res, out, work)
        STATS["convert"][f"{'strict' if strict else 'lenient'}: exit {res.exit_code}"] += 1
        if res.exit_code == 0:
            with LogReader(out) as r:
                for t in r.kinematics_topics():
                    k = r.kinematics(t)
                    assert (np.diff(k.t_ns) > 0).all() and (k.t_ns >= 0).all()
                    for f in ("position", "position_desired", "grasper_angle", "joint_positions"):
                        a = getattr(k, f, None)
                        assert a is None or np.isfinite(a).all(), f"{edits}: non-finite {f} written"
        assert sha(src) == before

    try:
        run()
    finally:
        shutil.rmtree(work, ignore_errors=True)


# -- model mutations ------------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
              st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=4)),
    max_leaves=12)


def _paths(doc: Any, prefix: tuple[Any, ...] = (), depth: int = 0) -> list[tuple[Any, ...]]:
    """Key paths into ``doc`` (lists: their first items only, to keep the list short)."""
    out = [prefix]
    if depth > 7:
        return out
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k), depth + 1)
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:2]):
            out += _paths(v, (*prefix, i), depth + 1)
    return out


def _set(doc: Any, path: tuple[Any, ...], value: Any, delete: bool) -> Any:
    if not path:
        return value
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    if delete and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return doc


def test_fuzz_model_files(model_file: Path, sample_logs: Path) -> None:
    from ctxlog.analysis import load_model

    doc = json.loads(model_file.read_text())
    paths = [p for p in _paths(doc) if "ndarray" not in p]
    work = Path(tempfile.mkdtemp(prefix="ctxlog-fuzz-"))
    log = sample_logs / "F1_grasper_open.mcap"

    @examples("model")
    @given(st.sampled_from(paths), JSON_VALUES, st.booleans())
    def run(path: tuple[Any, ...], value: Any, delete: bool) -> None:
        bad = _set(json.loads(json.dumps(doc)), path, value, delete)
        for p in work.iterdir():
            p.unlink()
        m = work / "m.json"
        m.write_text(json.dumps(bad))
        try:
            load_model(m)
            outcome = "loaded"
        except CtxlogError as err:
            assert err.exit_code == 3 and str(m) in str(err)
            outcome = "refused"
        STATS["model"][outcome] += 1
        if outcome == "loaded":  # a model that loads is used: annotate keeps the contract
            out = work / "out.mcap"
            res = runner.invoke(app, ["annotate", str(log), "-m", str(m), "-o", str(out), "--no-vision"])
            check_cli(res, out, work)
            STATS["model-annotate"][f"exit {res.exit_code}"] += 1

    try:
        run()
    finally:
        shutil.rmtree(work, ignore_errors=True)
