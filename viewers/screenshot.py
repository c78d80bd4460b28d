"""A screenshot of a review .rrd taken by the real Rerun viewer, headless, under Xvfb.

The viewer of rerun-sdk (``rerun FILE.rrd --window-size WxH --screenshot-to OUT.png``) renders
the file's default blueprint with Mesa's software Vulkan driver (lavapipe, ``WGPU_BACKEND=vulkan``)
on a private X server (``Xvfb -displayfd``), saves the picture and quits. On Debian/Ubuntu the
two packages it needs are ``xvfb`` and ``mesa-vulkan-drivers`` (:data:`APT_PACKAGES`). One
screenshot takes 20 to 40 s on 2 cores, for a 10 s or a 79 s log (lavapipe rasterises on the CPU).

The PNG is written atomically (``OUT.part.png``, then rename); on failure nothing is left behind.
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ctxlog.errors import OutputError

APT_PACKAGES = ("xvfb", "mesa-vulkan-drivers")
INSTALL_HINT = ("install them with `sudo apt-get update && sudo apt-get install -y "
                + " ".join(APT_PACKAGES) + "` (Debian/Ubuntu)")
DEFAULT_SIZE = (1600, 1000)  # logical points; the saved PNG is twice as large (2 px per point)
TIMEOUT_S = 600.0


class ScreenshotError(OutputError):
    """The viewer could not be started or did not save a screenshot (exit code 5, like any
    output that cannot be written)."""


@dataclass
class Screenshot:
    """What :func:`take_screenshot` did. Times in s, sizes in px."""

    rrd: str
    png: str
    window: tuple[int, int]  # logical points
    elapsed_s: float
    display: str  # the X display used (":N")
    viewer: str  # the rerun executable


def rerun_executable() -> str | None:
    """The ``rerun`` viewer next to this Python (the venv) or on PATH, or None."""
    here = Path(sys.executable).parent / "rerun"
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which("rerun")


def missing_tools() -> list[str]:
    """What is missing to take a screenshot: "Xvfb" and/or "rerun" (empty when all is there)."""
    return [name for name, found in (("Xvfb", shutil.which("Xvfb")), ("rerun", rerun_executable()))
            if not found]


def _start_xvfb(width: int, height: int) -> tuple[subprocess.Popen[bytes], str]:
    """A private X server; its screen is larger than twice the window so that the pointer (in
    the middle of the screen) hovers outside the viewer and draws no tooltip."""
    r, w = os.pipe()
    screen = f"{2 * width + 400}x{2 * height + 400}x24"
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", screen, "-nolisten", "tcp"],
                            pass_fds=(w,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    os.close(w)
    buf = b""
    deadline = time.monotonic() + 30.0
    with os.fdopen(r, "rb", buffering=0) as fd:
        while not buf.endswith(b"\n") and proc.poll() is None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                break  # Xvfb printed no display number within 30 s
            chunk = fd.read(16)
            if not chunk:
                break
            buf += chunk
    if not buf.strip().isdigit():
        _stop(proc)
        raise ScreenshotError(f"Xvfb did not start (exit code {proc.returncode}); check that "
                              f"`Xvfb -displayfd 1` runs on this machine")
    return proc, f":{int(buf)}"


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def take_screenshot(rrd: str | os.PathLike[str], png: str | os.PathLike[str], *,
                    size: tuple[int, int] = DEFAULT_SIZE, overwrite: bool = False,
                    timeout_s: float = TIMEOUT_S) -> Screenshot:
    """Open ``rrd`` in the real Rerun viewer under a private Xvfb and save its window to ``png``.

    Args:
        rrd: a review recording (``ctxlog review`` / :func:`viewers.review.export_review`).
        png: the picture to write (PNG, ``2 * size`` pixels).
        size: window size in logical points (width, height).
        overwrite: replace an existing ``png``.
        timeout_s: give up after this many seconds (s).

    Raises:
        ScreenshotError: Xvfb or the viewer is missing (the message says how to install them),
            the viewer failed, or it saved nothing within ``timeout_s``.
        OutputError: ``png`` exists (without ``overwrite``) or its directory is missing.
    """
    src, dst = Path(rrd), Path(png)
    if dst.exists() and not overwrite:
        raise OutputError(f"{dst}: exists (pass --force to replace it)")
    if not dst.parent.is_dir():
        raise OutputError(f"{dst}: directory {dst.parent} does not exist")
    missing = missing_tools()
    if "rerun" in missing:
        raise ScreenshotError("the Rerun viewer (`rerun`, from rerun-sdk) was not found next to this "
                              "Python or on PATH: `pip install rerun-sdk==0.41.0`")
    if "Xvfb" in missing:
        raise ScreenshotError(f"a screenshot needs Xvfb and Mesa's Vulkan driver: {INSTALL_HINT}")
    viewer = rerun_executable()
    assert viewer is not None
    t_start = time.perf_counter()
    part = dst.with_name(dst.stem + ".part.png")
    xvfb, display = _start_xvfb(*size)
    try:
        with tempfile.TemporaryDirectory(prefix="ctxlog-rerun-") as runtime:
            os.chmod(runtime, 0o700)
            env = {**os.environ, "DISPLAY": display, "WGPU_BACKEND": "vulkan",
                   "XDG_RUNTIME_DIR": runtime, "HOME": os.environ.get("HOME", runtime)}
            env.pop("WAYLAND_DISPLAY", None)
            cmd = [viewer, str(src), "--window-size", f"{size[0]}x{size[1]}",
                   "--screenshot-to", str(part)]
            try:
                res = subprocess.run(cmd, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                                     timeout=timeout_s, start_new_session=True, check=False)
            except subprocess.TimeoutExpired:
                raise ScreenshotError(f"{src}: the Rerun viewer saved no screenshot within "
                                      f"{timeout_s:.0f} s") from None
        if not part.is_file() or part.stat().st_size == 0:
            tail = (res.stderr or b"").decode(errors="replace").strip().splitlines()[-3:]
            raise ScreenshotError(f"{src}: the Rerun viewer (exit code {res.returncode}) saved no "
                                  f"screenshot; last output: {' | '.join(tail) or '-'}")
        os.replace(part, dst)
    finally:
        _stop(xvfb)
        if part.exists():
            part.unlink()
    return Screenshot(str(src), str(dst), size, time.perf_counter() - t_start, display, viewer)
