"""The review as the real Rerun viewer draws it: screenshots under Xvfb, checked pixel by pixel.

Skipped (with the reason and the install command) when Xvfb or the `rerun` viewer is missing.
Each screenshot takes 20-40 s on a 2-core box (Mesa's lavapipe renders on the CPU).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from viewers.review import export_review
from viewers.screenshot import INSTALL_HINT, ScreenshotError, missing_tools, take_screenshot

from .conftest import DURATION, FAILURE_S, LONG_SCALE, VIOLATION_S

needs_viewer = pytest.mark.skipif(bool(missing_tools()),
                                  reason=f"{' and '.join(missing_tools())} not found: {INSTALL_HINT}")

# Series colours of viewers.review (BGR, as OpenCV reads the PNG).
BGR = {"x": (60, 60, 230), "y": (70, 170, 40), "z": (230, 110, 50), "grasper": (20, 150, 240)}


def _coloured(img: np.ndarray) -> np.ndarray:
    """Pixels that are neither background nor grey text: lane bars and plot lines."""
    im = img.astype(np.int16)
    return (im.max(2) > 60) & (im.max(2) - im.min(2) > 25)


def _bands(mask: np.ndarray, y0: int, y1: int, min_frac: float = 0.02) -> list[tuple[int, int, int, int]]:
    """Horizontal bands of rows in [y0, y1) with coloured pixels: (top, bottom, x_min, x_max)."""
    rows = np.flatnonzero(mask[y0:y1].mean(1) > min_frac) + y0
    out: list[tuple[int, int, int, int]] = []
    for y in rows.tolist():
        xs = np.flatnonzero(mask[y])
        if out and y - out[-1][1] <= 4:
            top, _, a, b = out[-1]
            out[-1] = (top, y, min(a, int(xs.min())), max(b, int(xs.max())))
        else:
            out.append((y, y, int(xs.min()), int(xs.max())))
    return out


def check_picture(png: Path, duration_s: float) -> None:
    """The layout of viewers.blueprint, as drawn: lanes over the whole log, the time to react
    where it is in time, the 8 kinematic plots in their places, the event log's text."""
    img = cv2.imread(str(png))
    assert img is not None, png
    h, w = img.shape[:2]
    assert (w, h) == (3200, 2000)  # 1600x1000 points at 2 px per point
    assert img.reshape(-1, 3).std(0).min() > 15  # not blank (a black frame has std 0)
    mask = _coloured(img)
    x_split = int(0.40 * w)  # video and events | signals (column shares 2 : 3)
    right = np.zeros_like(mask)
    right[:, x_split:] = mask[:, x_split:]

    # Lanes: the top of the right column. ctxlog offline and ground truth span the whole log, so
    # their bars fill the view's width (a view of -25 s .. +30 s around the cursor would not).
    bands = [b for b in _bands(right, int(0.05 * h), int(0.33 * h)) if b[1] - b[0] > 20]  # lane bars
    full = [b for b in bands if b[3] - b[2] > 0.95 * (w - x_split)]
    assert len(full) >= 2, bands  # offline + ground truth (the fixture has no causal track)
    xa, xb = full[0][2], full[0][3]
    # The lowest lane is the time to react: a bar from the first violation to the failure.
    top, bottom, a, b = bands[-1]
    assert bands[-1] not in full, bands
    t_a, t_b = ((np.array([a, b]) - xa) / (xb - xa) * duration_s).tolist()
    assert t_a == pytest.approx(VIOLATION_S[0] / DURATION * duration_s, abs=0.02 * duration_s)
    assert t_b == pytest.approx(FAILURE_S / DURATION * duration_s, abs=0.02 * duration_s)
    # The violations lane sits between: its bars start at the first violation.
    viol = bands[-2]
    assert (viol[2] - xa) / (xb - xa) * duration_s == pytest.approx(
        VIOLATION_S[0] / DURATION * duration_s, abs=0.02 * duration_s)

    # Kinematics: x, y, z, grasper plots stacked top to bottom, left arm | right arm.
    im = img.astype(np.int16)
    y_plots = int(0.45 * h)
    mid = (x_split + w) // 2
    for lo, hi in ((x_split, mid), (mid, w)):
        centres = []
        for p in ("x", "y", "z", "grasper"):
            m = (np.abs(im - np.array(BGR[p])).max(2) < 40)[y_plots:, lo:hi]
            assert m.sum() > 500, (p, lo)  # a plotted line, not a stray pixel
            ys = np.flatnonzero(m.any(1))
            centres.append(float(np.median(ys)))
            assert np.ptp(np.flatnonzero(m.any(0))) > 0.8 * (hi - lo)  # spans the plot's width
        assert centres == sorted(centres), centres

    # Event log: text rows in the lower left (video above it).
    text = (img[int(0.62 * h):int(0.9 * h), :x_split].max(2) > 150).mean(1)
    assert (text > 0.01).sum() > 40


@needs_viewer
@pytest.mark.slow
@pytest.mark.parametrize("which", ["short", "long"])
def test_real_viewer_screenshot(which: str, annotated_log: Path, long_annotated_log: Path,
                                tmp_path: Path) -> None:
    log, duration = ((annotated_log, DURATION) if which == "short"
                     else (long_annotated_log, DURATION * LONG_SCALE))
    rrd = tmp_path / f"{which}.rrd"
    s = export_review(log, rrd)
    assert s.duration_s == pytest.approx(duration, abs=0.01)
    shot = take_screenshot(rrd, tmp_path / f"{which}.png")
    assert shot.png == str(tmp_path / f"{which}.png") and not (tmp_path / f"{which}.part.png").exists()
    check_picture(Path(shot.png), duration)


@needs_viewer
@pytest.mark.slow
def test_cli_screenshot(annotated_log: Path, tmp_path: Path) -> None:
    png, rrd = tmp_path / "cli.png", tmp_path / "cli.rrd"
    res = CliRunner().invoke(app, ["review", str(annotated_log), "-o", str(rrd), "--screenshot", str(png)])
    assert res.exit_code == 0, res.output
    assert f"screenshot: {png}" in res.output
    check_picture(png, DURATION)
    res = CliRunner().invoke(app, ["review", str(annotated_log), "-o", str(rrd), "--screenshot", str(png)])
    assert res.exit_code == 5 and "exists" in res.output  # refuses before exporting anything


def test_screenshot_without_xvfb_says_how_to_install(annotated_log: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))  # no Xvfb on PATH (nor rerun, unless in the venv)
    rrd = tmp_path / "a.rrd"
    res = CliRunner().invoke(app, ["review", str(annotated_log), "-o", str(rrd), "--screenshot",
                                   str(tmp_path / "a.png")])
    assert res.exit_code == 5
    assert "apt-get install -y xvfb mesa-vulkan-drivers" in res.output
    assert not rrd.exists()  # said before the export
    with pytest.raises(ScreenshotError, match="xvfb mesa-vulkan-drivers"):
        take_screenshot(rrd, tmp_path / "a.png")
