"""ScenarioError: the one-line message every bad input ends in (file, key, value, what is allowed)."""

from __future__ import annotations

import reprlib
import unicodedata
from typing import Any



def _unsafe_char(c: str) -> bool:
    """Characters that would break a one-line message or a file name: control characters (newline, tab, NUL, ...),
    line and paragraph separators and lone surrogates."""
    return unicodedata.category(c) in ("Cc", "Cs", "Zl", "Zp")


def _one_line(text: Any, limit: int = 400) -> str:
    """`text` as one printable line: unsafe characters escaped (\\n, \\x00, ...) and cut at `limit` characters."""
    text = str(text)
    if len(text) > limit:
        text = text[:limit] + "..."
    if any(_unsafe_char(c) for c in text):
        text = "".join(c.encode("unicode_escape", "backslashreplace").decode("ascii") if _unsafe_char(c) else c
                       for c in text)
    return text


class _ShortRepr(reprlib.Repr):
    """repr() that stays short for any value a YAML document can hold: long, nested, shared or self-referring
    containers are abbreviated, and integers too long to print in decimal are described."""

    def __init__(self):
        super().__init__()
        self.maxlevel, self.maxstring, self.maxlong, self.maxother = 3, 200, 40, 200
        self.maxlist = self.maxtuple = self.maxset = self.maxfrozenset = self.maxdict = 8

    def repr_int(self, x, level):
        try:
            return super().repr_int(x, level)
        except ValueError:  # more digits than sys.get_int_max_str_digits()
            return f"<an integer of {x.bit_length()} bits>"


_short_repr = _ShortRepr().repr


class ScenarioError(ValueError):
    """A scenario that cannot be run: says where (file, key), what (value) and what is allowed.

    The message is always one line: the value's repr is abbreviated, and control characters in the source, the key
    or the allowed text are escaped.
    """

    def __init__(self, source: str, key: str, value: Any, allowed: str):
        self.source, self.key, self.value, self.allowed = source, key, value, allowed
        shown = _short_repr(value) if not isinstance(value, str) or len(value) < 200 else repr(value[:200] + "...")
        super().__init__(f"{_one_line(source, 1000)}: {_one_line(key, 200)} = {_one_line(shown)}: "
                         f"{_one_line(allowed, 1000)}")
