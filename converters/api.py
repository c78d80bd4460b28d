"""Format registry and entry points: detect, discover, convert (re-exported by ``converters``).

Public API::

    from converters import convert, detect, discover
    detect("run.csv")            # -> "raven-csv" | "rosbag" | "jigsaws" | "compass" | "mcap" | None
    discover("archive/")         # -> [("raven-csv", Path | [csv, video, frames]), ("jigsaws", Path), ...]
    report = convert("run.csv", "run.mcap", video="run.mp4", frame_times="run_frames.csv")

Registry: each format has a detector (file suffix plus a look at the first bytes) and a
converter function ``(src, dst, **opts) -> ConversionReport``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ctxlog.log.mcapio import MCAP_MAGIC

from .common import ConversionReport, Repairs
from .errors import (
    BadInputError,
    ConversionError,
    EmptyDataError,
    StrictModeError,
    UnknownFormatError,
)

FORMATS = ("raven-csv", "rosbag", "jigsaws", "compass")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")
ROSBAG1_MAGIC = b"#ROSBAG V2.0"


def _head(path: Path, n: int = 16) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except OSError:
        return b""


def _is_rosbag2_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file() and (
        any(path.glob("*.db3")) or any(path.glob("*.mcap")))


def mcap_profile(path: str | os.PathLike[str]) -> str | None:
    """The header profile of an MCAP file ("ctxlog", "ros2", ...), or None if unreadable."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            return make_reader(f).get_header().profile
    except Exception:  # not MCAP, truncated, ...
        return None


def detect(path: str | os.PathLike[str]) -> str | None:
    """The format of ``path`` ("raven-csv", "rosbag", "jigsaws", "compass", "mcap") or None."""
    from .compass import looks_like_compass
    from .jigsaws import is_jigsaws
    from .raven import looks_like_raven_csv

    p = Path(path)
    if p.is_dir():
        if _is_rosbag2_dir(p):
            return "rosbag"
        return "jigsaws" if is_jigsaws(p) else None
    if not p.is_file():
        return None
    head = _head(p)
    if head.startswith(ROSBAG1_MAGIC):
        return "rosbag"
    if head.startswith(MCAP_MAGIC):
        # a ROS 2 bag stored as a lone .mcap file, or an already-canonical ctxlog log
        return "mcap"
    if p.suffix.lower() in (".csv", ".txt"):
        if looks_like_raven_csv(p):
            return "raven-csv"
        if looks_like_compass(p):
            return "compass"
        if is_jigsaws(p):
            return "jigsaws"
    return None


def video_siblings(csv_path: Path) -> tuple[Path | None, Path | None]:
    """``<stem>.mp4|.avi`` and ``<stem>_frames.csv`` next to a Raven CSV (naming convention)."""
    video = next((csv_path.with_suffix(s) for s in VIDEO_SUFFIXES if csv_path.with_suffix(s).is_file()),
                 None)
    frames = csv_path.with_name(csv_path.stem + "_frames.csv")
    return video, frames if frames.is_file() else None


def discover(folder: str | os.PathLike[str]) -> list[tuple[str, Path | list[Path]]]:
    """Every convertible input under ``folder``: (format, path or [csv, video, frame-times]).

    MCAP files are listed as "mcap" (already canonical, or a ROS 2 bag file); ROS 2 bag folders
    and JIGSAWS task folders are listed once as a folder; ``*_frames.csv`` files are consumed by
    their Raven CSV.
    """
    from .jigsaws import is_jigsaws_task, trials

    root = Path(folder)
    out: list[tuple[str, Path | list[Path]]] = []
    taken: set[Path] = set()
    for d in sorted([root, *(q for q in root.rglob("*") if q.is_dir())]):
        if any(d.is_relative_to(t) for t in taken):
            continue
        if _is_rosbag2_dir(d):
            out.append(("rosbag", d))
            taken.add(d)
        elif is_jigsaws_task(d):
            out.extend(("jigsaws", t) for t in trials(d))
            taken.add(d)
    for f in sorted(q for q in root.rglob("*") if q.is_file()):
        if any(f.is_relative_to(t) for t in taken) or f.name.endswith("_frames.csv"):
            continue
        fmt = detect(f)
        if fmt is None:
            continue
        if fmt == "raven-csv":
            video, frames = video_siblings(f)
            out.append((fmt, [f, *([video] if video else []), *([frames] if frames else [])]
                        if video else f))
        else:
            out.append((fmt, f))
    return out


def _converter(fmt: str) -> Callable[..., ConversionReport]:
    if fmt == "raven-csv":
        from .raven import convert_raven_csv

        return convert_raven_csv
    if fmt == "rosbag":
        from .rosbag import convert_rosbag

        return convert_rosbag
    if fmt == "jigsaws":
        from .jigsaws import convert_jigsaws

        return convert_jigsaws
    if fmt == "compass":
        from .compass import convert_compass

        return convert_compass
    raise UnknownFormatError(f"unknown format {fmt!r} (expected one of {', '.join(FORMATS)})")


def convert(src: str | os.PathLike[str] | list[str | os.PathLike[str]], dst: str | os.PathLike[str],
            *, format: str = "auto", **opts: Any) -> ConversionReport:
    """Convert ``src`` (a file, a bag folder, a JIGSAWS trial or task folder; several ROS 1 bags
    as a list) to ``dst``.

    Options (all keyword): ``strict``, ``force``, ``time_source`` ("stamp"/"receive"),
    ``runlevels`` (Raven), ``topic_map`` (bags, TOML path), ``video``, ``frame_times``,
    ``video_start_ns``, ``video_fps``, ``camera``, ``jpeg_quality``, ``t0_ns`` (JIGSAWS),
    ``data_rows_only`` (COMPASS). For a JIGSAWS task folder ``dst`` is a directory.
    For a Raven CSV without ``video``, ``<stem>.mp4|.avi`` + ``<stem>_frames.csv`` siblings are
    picked up unless ``siblings=False``.
    """
    srcs = [Path(s) for s in (src if isinstance(src, list | tuple) else [src])]
    if not srcs:
        raise BadInputError("no source given")
    for s in srcs:
        if not s.exists():
            raise BadInputError(f"{s}: no such file or directory")
    fmt = format
    if fmt == "auto":
        found = {s: detect(s) for s in srcs}
        kinds = set(found.values())
        if None in kinds:
            bad = next(s for s, k in found.items() if k is None)
            raise UnknownFormatError(
                f"{bad}: format not recognised (expected a rostopic CSV with %time and raven_state "
                f"columns, a ROS 1 .bag, a ROS 2 bag folder, a JIGSAWS trial/task, or a COMPASS CSV); "
                f"pass --format")
        if kinds == {"mcap"}:
            for s in srcs:
                prof = mcap_profile(s)
                if prof != "ros2":
                    raise UnknownFormatError(
                        f"{s}: an MCAP file with profile {prof!r}"
                        + (": already a canonical ctxlog log, nothing to convert (see `ctxlog info`)"
                           if prof == "ctxlog" else ", not a ROS 2 bag (expected profile 'ros2')"))
            fmt = "rosbag"  # a lone ROS 2 .mcap bag
        elif len(kinds) > 1:
            raise BadInputError(f"sources of different formats: {', '.join(sorted(map(str, kinds)))}")
        else:
            only = kinds.pop()
            assert only is not None  # an unrecognised source was rejected above
            fmt = only
    if len(srcs) > 1 and fmt != "rosbag":
        raise BadInputError(f"{fmt}: convert one source per output (got {len(srcs)}); "
                            f"only ROS bags can be merged into one log")
    unused_video = None
    if fmt == "raven-csv" and opts.get("video") is None and opts.pop("siblings", True):
        video, frames = video_siblings(srcs[0])
        if video is not None and (frames is not None or opts.get("video_start_ns") is not None):
            opts["video"], opts["frame_times"] = video, opts.get("frame_times") or frames
        elif video is not None:
            unused_video = video
    opts.pop("siblings", None)
    fn = _converter(fmt)
    report = fn(srcs if fmt == "rosbag" else srcs[0], dst, **opts)
    if unused_video is not None:
        report.notes.append(f"{unused_video} not added: no {srcs[0].stem}_frames.csv next to it "
                            f"(pass --frame-times, or --video-start-ns and --video-fps)")
    return report


__all__ = ["FORMATS", "BadInputError", "ConversionError", "ConversionReport", "EmptyDataError",
           "Repairs", "StrictModeError", "UnknownFormatError", "convert", "detect", "discover",
           "mcap_profile", "video_siblings"]
