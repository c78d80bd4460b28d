"""Canonical ctxlog logs (MCAP): read, write, rewrite, recover, and the schemas they carry."""

from .errors import (
    ChannelNotFoundError,
    LogReadError,
    LogWriteError,
    NotMcapError,
    SchemaMismatchError,
    TruncatedLogError,
)
from .inspect import LogInfo, inspect_log
from .reader import ChannelInfo, EventRecord, Frame, LogReader, LogRecord, check_mcap
from .recover import RecoveryReport, recover
from .rewrite import rewrite
from .schemas import UNLABELLED, Kinematics, KinLayout, Labels, Topic
from .writer import LogWriter

__all__ = [
    "UNLABELLED",
    "ChannelInfo",
    "ChannelNotFoundError",
    "EventRecord",
    "Frame",
    "KinLayout",
    "Kinematics",
    "Labels",
    "LogInfo",
    "LogReadError",
    "LogReader",
    "LogRecord",
    "LogWriteError",
    "LogWriter",
    "NotMcapError",
    "RecoveryReport",
    "SchemaMismatchError",
    "Topic",
    "TruncatedLogError",
    "check_mcap",
    "inspect_log",
    "recover",
    "rewrite",
]
