"""Bounds on what a scenario document may be. A scenario is a few kB of YAML a dozen nodes deep at most; these keep
a broken or hostile file (or --set value) from exhausting memory, time or Python's stack before it is refused."""

from __future__ import annotations



MAX_FILE_BYTES = 1 << 20  # 1 MiB
MAX_DEPTH = 32  # nesting of mappings and sequences, aliases expanded
MAX_NODES = 100_000  # nodes once every alias is expanded (a "billion laughs" document has 10^9)
MAX_INT_CHARS = 1000  # an integer scalar's text (Python refuses to read or print more than 4300 digits)
MAX_EXTENDS = 32  # files in one `extends` chain
MAX_SWEEP_TRIALS = 10_000  # trials one sweep may expand to
MAX_NAME_CHARS = 100
