"""The Raven CSV converter's output, byte for byte: sha256 of whole output files, pinned.

The pins are the outputs of the converter at commit 9282dbf (main before the converter's speed
work, issue #15 item 8), written by running :func:`convert_case` for each case with a checkout
of that commit first on ``sys.path`` (``git worktree add /tmp/old 9282dbf``, then
``PYTHONPATH=/tmp/old python -c "from tests.converters.test_raven_bytes import ..."``). A faster
converter must write the same bytes. The inputs are real: the raw sample recordings
(sample_logs/raw), a copy of one with the damage the converter repairs, and raven2_sim's
range.csv. Each input is converted from its own directory under a fixed relative name (the
provenance record stores the path) with the ctxlog version fixed to the one of the pins (it is
in the MCAP header and the provenance). The compressed bytes are zstd's, so the pins hold for
the zstd library they were made with; with another the test skips, saying so.

A deliberate change of the output (format, provenance, repairs) means new pins: note the commit
and why in CHANGELOG.md. The two damaged cases are pinned at branch h-gaps (issue #18: the repair
messages give times as seconds from the first sample instead of epoch ns); their messages and
every other metadata record are those of 9282dbf, byte for byte.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any

import pytest
import zstandard

from converters import api as converters
from converters.raven import convert_raven_csv
from ctxlog.log import LogReader

SAMPLE_RAW = Path(__file__).resolve().parents[2] / "sample_logs" / "raw"
PIN_VERSION = "0.1.0"  # ctxlog.__version__ when the pins were made
PIN_ZSTD = (1, 6, 0)  # zstandard.ZSTD_VERSION when the pins were made

# case -> (input name, options, sha256 of the output at 9282dbf; the damaged cases: see above)
CASES: dict[str, tuple[str, dict[str, Any], str]] = {
    "S1_T1": ("S1_T1.csv", {}, "fd01a724896a10831673970a1d55edd93fc8b6733f23b7b81a57d7b88e7937e0"),
    "S5_T1_receive_all_runlevels": ("S5_T1.csv", {"time_source": "receive", "runlevels": None},
                                    "0c6cce2189bc2163a392da106568ba75c5567a34c3dbb9ad25b98471c29b9cb1"),
    "S1_T1_damaged_small_blocks": ("S1_T1_damaged.csv", {"block_size": 1 << 14, "block_rows": 1500},
                                   "caaf456a52f73223482e8f05b88e89f5b9f819e2822ba558e53466c03eb725db"),
    "S1_T1_damaged": ("S1_T1_damaged.csv", {},
                      "e9d754f4405485ff910ea3e858f66e8ff5af09a150692573dceccff4cd3aac71"),
    "range": ("range.csv", {}, "b29c1f975ea24bd32a066a501134150f94a3dbee75044bee5a312c3d8ad3e6b0"),
}


def damaged_copy(src: Path, dst: Path) -> Path:
    """``src`` (a raven_state CSV of a few thousand rows) with what the converter repairs: a
    duplicated stamp, a swap, rows far out of order, NaN / empty / infinite / out-of-range
    cells, a missing stamp, an E-stop row, a row with an extra cell and a cut-short last row."""
    lines = src.read_text().splitlines()
    head = lines[0].split(",")
    pos1, jpos3, ori0 = head.index("field.pos1"), head.index("field.jpos3"), head.index("field.ori0")
    stamp, runlevel = head.index("field.hdr.stamp"), head.index("field.runlevel")

    def cell(k: int, col: int, value: str) -> None:
        cells = lines[k].split(",")
        cells[col] = value
        lines[k] = ",".join(cells)

    lines[101] = lines[100]
    lines[200], lines[201] = lines[201], lines[200]
    cell(300, pos1, "nan")
    cell(400, jpos3, "inf")
    cell(500, ori0, "1e300")
    cell(600, pos1, "")
    cell(700, runlevel, "0")
    cell(800, stamp, "")
    lines[900] += ",1"
    late = lines[1500:1505]
    del lines[1500:1505]
    lines[4000:4000] = late  # 2500 rows late: sorted within one block, dropped as late with small blocks
    lines[2500:2510] = lines[2500:2510][::-1]
    lines[-1] = lines[-1][: len(lines[-1]) // 2]
    dst.write_text("\n".join(lines) + "\n")
    return dst


def prepare(case: str, workdir: Path, shared: Path | None) -> Path:
    """Put the input of ``case`` into ``workdir`` under its fixed name."""
    name = CASES[case][0]
    if name == "range.csv":
        if shared is None:
            raise FileNotFoundError("range.csv needs ../shared/data")
        shutil.copy(shared / "raven2_sim" / "teleop_data" / "range.csv", workdir / name)
    elif name == "S1_T1_damaged.csv":
        damaged_copy(SAMPLE_RAW / "S1_T1.csv", workdir / name)
    else:
        shutil.copy(SAMPLE_RAW / name, workdir / name)
    return workdir / name


def convert_case(case: str, workdir: Path, shared: Path | None = None) -> tuple[str, Any]:
    """Convert ``case`` inside ``workdir`` (relative paths) -> (sha256 of the output, report)."""
    prepare(case, workdir, shared)
    name, opts, _ = CASES[case]
    here = Path.cwd()
    os.chdir(workdir)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # repairs are warned too; the report lists them
            if "block_rows" in opts:
                rep = convert_raven_csv(name, "out.mcap", **opts)
            else:
                rep = converters.convert(name, "out.mcap", format="raven-csv", siblings=False, **opts)
    finally:
        os.chdir(here)
    return hashlib.sha256((workdir / "out.mcap").read_bytes()).hexdigest(), rep


@pytest.fixture
def pinned_version(monkeypatch: pytest.MonkeyPatch) -> None:
    """The ctxlog version of the pins in the MCAP header and the provenance record."""
    if zstandard.ZSTD_VERSION != PIN_ZSTD:
        pytest.skip(f"pins made with zstd {PIN_ZSTD}, this is zstd {zstandard.ZSTD_VERSION}: other "
                    f"compressed bytes")
    monkeypatch.setattr("ctxlog.log.writer.__version__", PIN_VERSION)
    monkeypatch.setattr("converters.common.__version__", PIN_VERSION)


@pytest.mark.parametrize("case", [c for c in CASES if c != "range"])
def test_sample_outputs_are_byte_identical_to_the_pins(case: str, tmp_path: Path,
                                                       pinned_version: None) -> None:
    sha, rep = convert_case(case, tmp_path)
    assert sha == CASES[case][2], f"{case}: the output bytes changed"
    with LogReader(tmp_path / "out.mcap") as r:
        meta = r.metadata()
    assert json.loads(meta["ctxlog.provenance"]["source_files"])[0]["path"] == CASES[case][0]
    if "damaged" in case:  # every repair is still made and reported
        kinds = {r["kind"] for r in rep.repairs}
        assert {"dropped_duplicate_stamps", "sorted_timestamps", "dropped_nan_rows",
                "dropped_malformed_rows"} <= kinds
        assert ("dropped_late_rows" in kinds) == ("block_rows" in CASES[case][1])
        assert rep.dropped["runlevel not in [2, 3]"] >= 1
        assert len(json.loads(meta["ctxlog.repairs"]["repairs"])) == len(rep.repairs)


def test_range_csv_output_is_byte_identical_to_the_pin(tmp_path: Path, shared_data: Path,
                                                       pinned_version: None) -> None:
    sha, rep = convert_case("range", tmp_path, shared_data)
    assert sha == CASES["range"][2]
    assert rep.rows["/kinematics/left"] > 60_000
