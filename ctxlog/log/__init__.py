"""Canonical ctxlog logs (MCAP): read, write, rewrite, recover, and the schemas they carry."""

from .errors import (
    ChannelNotFoundError,
    DamagedChunkError,
    DamagedLogError,
    LogReadError,
    LogWriteError,
    NotMcapError,
    SchemaMismatchError,
    TruncatedLogError,
)
from .inspect import LogInfo, inspect_log
from .mcapio import MCAP_MAGIC, McapWriter
from .names import (
    ANNOTATION_RECORDS,
    Analysis,
    Attachment,
    Key,
    LogSource,
    Meta,
    Topic,
    decoding_of,
    with_decoding,
)
from .reader import (
    ChannelInfo,
    ChunkCheck,
    ChunkDamage,
    EventRecord,
    Frame,
    LogReader,
    LogRecord,
    check_mcap,
)
from .recover import RecoveryReport, damage_found, data_quality, recover, salvage
from .rewrite import rewrite
from .schemas import UNLABELLED, Kinematics, KinLayout, Labels
from .writer import LogWriter, write_text_atomic

__all__ = [
    "ANNOTATION_RECORDS",
    "MCAP_MAGIC",
    "UNLABELLED",
    "Analysis",
    "Attachment",
    "ChannelInfo",
    "ChannelNotFoundError",
    "ChunkCheck",
    "ChunkDamage",
    "DamagedChunkError",
    "DamagedLogError",
    "EventRecord",
    "Frame",
    "Key",
    "KinLayout",
    "Kinematics",
    "Labels",
    "LogInfo",
    "LogReadError",
    "LogReader",
    "LogRecord",
    "LogSource",
    "LogWriteError",
    "LogWriter",
    "McapWriter",
    "Meta",
    "NotMcapError",
    "RecoveryReport",
    "SchemaMismatchError",
    "Topic",
    "TruncatedLogError",
    "check_mcap",
    "damage_found",
    "data_quality",
    "decoding_of",
    "inspect_log",
    "recover",
    "rewrite",
    "salvage",
    "with_decoding",
    "write_text_atomic",
]
