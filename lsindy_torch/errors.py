"""The one base class of the errors a user can fix: a bad config key, data file or checkpoint.

The console scripts (``lsindy_torch.cli``) print a :class:`UserError` as one line,
``error: <message>``, and exit with code 2: the message already names the file, column,
row or config key and the fix, so a traceback would only bury it. Any other exception is
a bug of the package and keeps its traceback. ``UserError`` derives from ``ValueError`` so
that code catching ``ValueError`` (and older tests) keeps working.
"""
from __future__ import annotations

__all__ = ["UserError", "DataError", "ConfigError"]


class UserError(ValueError):
    """A problem with what the user gave (config, data, checkpoint, directory), not a bug."""


class DataError(UserError):
    """Data that cannot be used as given: unreadable, constant, too short, implausible."""


class ConfigError(UserError):
    """A config value is invalid; ``field`` is its dotted name (``output_error.horizon``),
    which the message starts with."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field} {message}")
        self.field = field
