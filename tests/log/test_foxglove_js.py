"""The MCAP files ctxlog writes open in Foxglove's own TypeScript reader (@mcap/core) and their
protobuf kinematics decode from the embedded schema with protobufjs, as in Foxglove's plot panel."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ctxlog.log import Kinematics

TOOL = Path(__file__).resolve().parents[2] / "tools" / "foxglove_check"


@pytest.fixture(scope="module")
def foxglove_tool() -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm not installed: Foxglove's TypeScript reader cannot run here")
    if not (TOOL / "node_modules" / "@mcap" / "core").is_dir():
        try:
            subprocess.run(["npm", "install", "--silent", "--no-audit", "--no-fund"], cwd=TOOL,
                           check=True, timeout=300, capture_output=True)
        except (subprocess.SubprocessError, OSError) as err:
            pytest.skip(f"cannot install Foxglove's @mcap/core from the npm registry: {err}")
    return TOOL


def test_foxglove_reader_decodes_every_channel(foxglove_tool: Path, log_file: Path,
                                               kin: Kinematics) -> None:
    out = subprocess.run(["node", str(foxglove_tool / "check.mjs"), str(log_file)], check=True,
                         capture_output=True, text=True, timeout=120)
    res = json.loads(out.stdout)
    assert res["/kinematics/left"]["count"] == len(kin)
    assert res["/kinematics/right"]["count"] == 5000
    assert res["/camera/endoscope"]["count"] == 150
    first = res["/kinematics/left"]["first"]
    assert first["position"]["x"] == kin.position[0, 0]
    assert first["grasper_angle"] == kin.grasper_angle[0]
    assert first["joint_positions"] == list(kin.joint_positions[0])
    assert int(first["timestamp_ns"]) == int(kin.t_ns[0])
    assert res["/camera/endoscope"]["first"]["format"] == "jpeg"
    assert res["/labels/subtask"]["first"]["name"] == "S0"
