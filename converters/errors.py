"""Errors raised by the converters (all are :class:`ctxlog.errors.ConversionError`)."""

from __future__ import annotations

from ctxlog.errors import ConversionError


class UnknownFormatError(ConversionError):
    """No converter recognises the input."""


class BadInputError(ConversionError):
    """The input is malformed at a given place (file, line or timestamp)."""


class StrictModeError(BadInputError):
    """A repairable problem, refused because ``strict=True`` (``--strict``)."""


class EmptyDataError(BadInputError):
    """The input holds no usable samples (e.g. every row is empty)."""


__all__ = ["BadInputError", "ConversionError", "EmptyDataError", "StrictModeError",
           "UnknownFormatError"]
