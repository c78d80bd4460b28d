"""Converters: source recordings -> canonical ctxlog MCAP logs (docs/converters.md).

Public API (also importable from :mod:`converters.api`)::

    from converters import convert, detect, discover
    detect("run.csv")            # -> "raven-csv" | "rosbag" | "jigsaws" | "compass" | "mcap" | None
    discover("archive/")         # -> [("raven-csv", Path | [csv, video, frames]), ("jigsaws", Path), ...]
    report = convert("run.csv", "run.mcap", video="run.mp4", frame_times="run_frames.csv")
"""

from __future__ import annotations

from .api import (
    FORMATS,
    BadInputError,
    ConversionError,
    ConversionReport,
    EmptyDataError,
    Repairs,
    StrictModeError,
    UnknownFormatError,
    convert,
    detect,
    discover,
    mcap_profile,
    video_siblings,
)

__all__ = ["FORMATS", "BadInputError", "ConversionError", "ConversionReport", "EmptyDataError",
           "Repairs", "StrictModeError", "UnknownFormatError", "convert", "detect", "discover",
           "mcap_profile", "video_siblings"]
