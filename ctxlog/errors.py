"""Exception root, typed warnings and exit codes shared by every ctxlog layer.

Imports nothing from ctxlog, so every layer may import it.
"""

from __future__ import annotations

# Exit codes of the ``ctxlog`` command (documented in README.md).
EXIT_OK = 0
EXIT_INTERNAL = 1  # a bug: an unexpected exception (run with --debug for the traceback)
EXIT_USAGE = 2  # bad command-line arguments (click's own code)
EXIT_INPUT = 3  # an input file is unreadable, malformed or of the wrong kind
EXIT_TRUNCATED = 4  # an MCAP file is truncated (no footer); `ctxlog recover` can salvage it
EXIT_OUTPUT = 5  # the output cannot be written (exists without --force, directory missing, ...)
EXIT_FINDINGS = 6  # the command ran and found safety problems (used with --fail-on-findings)


class CtxlogError(Exception):
    """Root of every error ctxlog raises on purpose; the CLI maps them to exit codes."""

    exit_code: int = EXIT_INPUT


class InputError(CtxlogError):
    """An input file cannot be used: it names the file, the place and what was expected."""

    exit_code = EXIT_INPUT


class OutputError(CtxlogError):
    """An output cannot be written."""

    exit_code = EXIT_OUTPUT


class ConversionError(InputError):
    """A source file cannot be converted to a canonical log."""


class ModelError(InputError):
    """A model file is missing, malformed, or does not fit the log it is applied to."""


class NotFittedError(ModelError):
    """A learner (segmenter, constraints, error detector, risk model) was used before ``fit``.

    The analysis layer raises :class:`ctxlog.analysis.estimator.NotFittedError`, a subclass that
    is also scikit-learn's ``NotFittedError`` (a ``ValueError`` and an ``AttributeError``); this
    base keeps scikit-learn out of ``ctxlog.errors``, which every layer imports. As a
    ``ModelError`` the CLI reports it in one line with exit code 3."""


class CtxlogWarning(UserWarning):
    """Root of ctxlog's warnings."""


class RepairWarning(CtxlogWarning):
    """A converter repaired its input (the repair is also listed in the output's metadata)."""


class MigrationWarning(CtxlogWarning):
    """A file written by an older ctxlog was migrated to the current layout where it lies (the
    message names the file and what changed)."""


class ShortSegmentWarning(CtxlogWarning):
    """A segment is shorter than the minimum a method supports."""
