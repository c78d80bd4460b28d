"""Ctrl-C during `ctxlog audit`: a real subprocess gets SIGINT while its workers are writing."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from .fixtures import make_archive, model_file

# The real CLI, with one stand-in: the analyzer stage writes its output through the real
# LogWriter and holds it open (the .part file exists) until the worker is stopped; the fixture
# model is not a trained one, so the early model check is switched off.
DRIVER = """
import sys, time
from pathlib import Path
import numpy as np
import ctxlog.analysis
import ctxlog.audit.runner as runner
from ctxlog.log import LogWriter

FLAGS = Path(sys.argv[1])
ctxlog.analysis.load_model = lambda path: None

def writing_annotate(src, dst, task):
    with LogWriter(dst, overwrite=True) as w:
        w.write_scalars("/x", np.array([10**18]), np.array([1.0]))
        w.writer.flush()
        (FLAGS / (Path(task.out_dir).name + ".writing")).touch()
        time.sleep(300)
    return {}

runner.default_annotate = writing_annotate
from ctxlog.cli import main
sys.argv = ["ctxlog", "audit", *sys.argv[2:]]
main()
"""


def test_sigint_stops_the_workers_and_leaves_no_part_file(tmp_path: Path) -> None:
    make_archive(tmp_path / "archive")
    model = model_file(tmp_path / "model.json")
    out, flags = tmp_path / "out", tmp_path / "flags"
    flags.mkdir()
    (tmp_path / "driver.py").write_text(DRIVER)
    proc = subprocess.Popen([sys.executable, str(tmp_path / "driver.py"), str(flags), str(tmp_path / "archive"),
                             "--model", str(model), "-o", str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(list(flags.iterdir())) < 2:  # both workers hold an open annotated.mcap.part
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the workers never started writing"
            time.sleep(0.05)
        parts = sorted(out.rglob("*.part"))
        assert [p.name for p in parts] == ["annotated.mcap.part"] * 2
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: the whole group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted:" in err and "Run the same command again to resume" in err
    assert "0 of " in err  # no log finished
    assert list(tmp_path.rglob("*.part")) == []
    assert list(tmp_path.rglob(".*.replaced-*")) == []
    try:  # no worker outlived the audit
        os.killpg(proc.pid, 0)
        survivors = True
    except ProcessLookupError:
        survivors = False
    assert not survivors
    with sqlite3.connect(out / "audit.sqlite") as db:
        assert db.execute("SELECT status FROM runs").fetchall() == [("interrupted",)]
        assert db.execute("SELECT COUNT(*) FROM results WHERE status = 'started'").fetchone()[0] == 2
