"""Errors of the canonical log layer."""

from __future__ import annotations

from ..errors import EXIT_TRUNCATED, InputError, OutputError
from .mcapio import MCAP_MAGIC


class LogReadError(InputError):
    """A log cannot be read."""


class NotMcapError(LogReadError):
    """The file is not an MCAP file (bad magic)."""

    def __init__(self, path: object, head: bytes) -> None:
        super().__init__(
            f"{path}: not an MCAP file (first bytes {head[:8]!r}, expected {MCAP_MAGIC!r})"
        )


class TruncatedLogError(LogReadError):
    """The MCAP file has no footer/summary, as a crashed recorder leaves it."""

    exit_code = EXIT_TRUNCATED

    def __init__(self, path: object, detail: str = "") -> None:
        extra = f" ({detail})" if detail else ""
        super().__init__(
            f"{path}: truncated MCAP file: no summary or footer{extra}. "
            f"Salvage every complete chunk with: ctxlog recover {path} RECOVERED.mcap"
        )


class ChannelNotFoundError(LogReadError):
    """A requested topic is not in the log."""

    def __init__(self, path: object, topic: str, available: list[str]) -> None:
        super().__init__(
            f"{path}: no channel {topic!r}; channels in the log: {', '.join(sorted(available)) or 'none'}"
        )


class SchemaMismatchError(LogReadError):
    """A channel does not carry the schema a reader expected."""


class LogWriteError(OutputError):
    """A log cannot be written."""


class DamagedChunkError(LogReadError):
    """A chunk of an MCAP file fails its CRC, decompression or decoding: its data is not evidence.

    ``offset`` is the byte offset of the chunk record in the file, ``topics`` the channels the
    chunk holds (from its message indexes) and ``reason`` what failed.
    """

    def __init__(self, path: object, offset: int, topics: tuple[str, ...] | list[str], reason: str) -> None:
        self.path, self.offset, self.topics, self.reason = path, int(offset), tuple(topics), reason
        chans = ", ".join(self.topics) or "no indexed channel"
        super().__init__(
            f"{path}: damaged chunk at byte offset {self.offset} (channels {chans}): {reason}. "
            f"Its messages cannot be trusted. Keep every intact chunk with: ctxlog recover {path} "
            f"RECOVERED.mcap (or pass --salvage to analyse the intact part)"
        )


class DamagedLogError(LogReadError):
    """A part of an MCAP file outside the chunks (summary, header, metadata) is damaged."""

    def __init__(self, path: object, where: str, reason: str) -> None:
        self.path, self.where, self.reason = path, where, reason
        super().__init__(
            f"{path}: damaged {where}: {reason}. Rebuild the file from its intact chunks with: "
            f"ctxlog recover {path} RECOVERED.mcap"
        )
