"""`param`: a schema field with its default, unit, range or choices and doc (the metadata the loader checks)."""

from __future__ import annotations

from dataclasses import field


def param(default, *, unit: str = "", lo: float | None = None, hi: float | None = None,
          choices: tuple | None = None, doc: str = "", lo_open: bool = False, file_name: bool = False):
    """A schema field: its default, unit, inclusive range (or open lower bound) or choices, and a one-line doc;
    `file_name`: a string that becomes part of a file name (the default output folder)."""
    meta = {"unit": unit, "lo": lo, "hi": hi, "choices": choices, "doc": doc, "lo_open": lo_open,
            "file_name": file_name}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)
