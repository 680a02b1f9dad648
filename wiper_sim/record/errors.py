"""The one exception family of run logs: every failure to read or write a log names the file and the byte
offset or topic."""

from __future__ import annotations


class LogError(Exception):
    """A log that cannot be read or written as asked; the message names the file, the byte offset or topic,
    and what was read."""


class LogExistsError(LogError, FileExistsError):
    """The log file exists and `overwrite` was not asked for."""
