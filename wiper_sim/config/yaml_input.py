"""Reading a scenario file's YAML within bounds: UTF-8 text only, no deeper than MAX_DEPTH, no more than MAX_NODES
once aliases are expanded, scalars PyYAML cannot read refused with their position."""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Any

import yaml

from wiper_sim.config.bounds import MAX_DEPTH, MAX_FILE_BYTES, MAX_INT_CHARS, MAX_NODES
from wiper_sim.config.errors import ScenarioError, _short_repr


# --------------------------------------------------------------------------------------------- reading YAML


class _RefusedYAML(yaml.MarkedYAMLError):
    """A YAML document the loader will not build: beyond one of the bounds above, or a scalar its tag cannot read."""


def _guard_scalar(construct, what: str):
    """Wrap one of SafeConstructor's scalar constructors. On malformed scalars PyYAML raises ValueError (`!!int abc`,
    `0b_`, `2001-02-30`, a 5000-digit integer), IndexError (`!!int ''`), KeyError (`!!bool maybe`) or AttributeError
    (`!!timestamp x`) rather than a YAMLError; those become a marked error naming the scalar."""

    def method(self, node):
        if what == "an integer" and isinstance(node.value, str) and len(node.value) > MAX_INT_CHARS:
            raise _RefusedYAML(None, None, f"an integer written with {len(node.value)} characters is too large to "
                               f"read (at most {MAX_INT_CHARS})", node.start_mark)
        try:
            return construct(self, node)
        except (ValueError, IndexError, KeyError, AttributeError):
            tag = node.tag.replace("tag:yaml.org,2002:", "!!")
            raise _RefusedYAML(None, None, f"cannot read {_short_repr(node.value)} as {what} ({tag})",
                               node.start_mark) from None

    return method


class _BoundedLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses, before building anything, documents nested deeper than MAX_DEPTH (PyYAML's
    composer recurses, and would end in a RecursionError), with more than MAX_NODES nodes once aliases are expanded
    (safe_load shares aliased nodes, but everything that walks the result expands them), or whose aliases refer to
    their own anchor; and that reads malformed numbers and dates as marked errors."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _RefusedYAML(None, None, f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    construct_yaml_int = _guard_scalar(yaml.SafeLoader.construct_yaml_int, "an integer")
    construct_yaml_float = _guard_scalar(yaml.SafeLoader.construct_yaml_float, "a number")
    construct_yaml_bool = _guard_scalar(yaml.SafeLoader.construct_yaml_bool, "true or false")
    construct_yaml_timestamp = _guard_scalar(yaml.SafeLoader.construct_yaml_timestamp, "a date")


for _tag, _method in (("bool", "construct_yaml_bool"), ("int", "construct_yaml_int"),
                      ("float", "construct_yaml_float"), ("timestamp", "construct_yaml_timestamp")):
    _BoundedLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", getattr(_BoundedLoader, _method))


def _check_node_graph(root: yaml.Node) -> None:
    """Refuse a composed document whose aliases refer to their own anchor, or that expands (every alias replaced by
    a copy of its anchor) to more than MAX_NODES nodes or MAX_DEPTH levels. Iterative, each node visited once."""
    size: dict[int, int] = {}
    height: dict[int, int] = {}
    open_nodes: set[int] = set()  # the nodes whose children are being visited: the current path from the root
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]

    def children(node):
        if isinstance(node, yaml.SequenceNode):
            return node.value
        if isinstance(node, yaml.MappingNode):
            return [n for pair in node.value for n in pair]
        return []

    while stack:
        node, finished = stack.pop()
        key = id(node)
        if finished:
            open_nodes.discard(key)
            kids = children(node)
            size[key] = 1 + sum(size[id(k)] for k in kids)
            height[key] = 1 + max((height[id(k)] for k in kids), default=0)
            if size[key] > MAX_NODES:
                raise _RefusedYAML(None, None, f"more than {MAX_NODES} nodes once its aliases are expanded",
                                   node.start_mark)
            if height[key] > MAX_DEPTH:
                raise _RefusedYAML(None, None, f"nested deeper than {MAX_DEPTH} levels once its aliases are "
                                   "expanded", node.start_mark)
            continue
        if key in size:
            continue
        if key in open_nodes:
            raise _RefusedYAML(None, None, "an alias refers to the collection it is part of", node.start_mark)
        open_nodes.add(key)
        stack.append((node, True))
        stack.extend((k, False) for k in children(node) if id(k) not in size)


def _load_yaml(text: str) -> Any:
    """yaml.safe_load within the bounds of _BoundedLoader; raises yaml.YAMLError (a _RefusedYAML past a bound)."""
    loader = _BoundedLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_node_graph(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _yaml_problem(exc: yaml.YAMLError, text: str) -> tuple[str, bool, str]:
    """(where, refused, what) for a YAML error: 'line L, column C', whether it is past one of the loader's bounds
    (rather than not YAML at all) and PyYAML's problem."""
    if isinstance(exc, yaml.reader.ReaderError):  # a character YAML does not allow (NUL, other control characters)
        line = text.count("\n", 0, exc.position) + 1
        column = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        char = f"#x{exc.character:04x}" if isinstance(exc.character, int) else repr(exc.character)
        return (f"line {line}, column {column}", False,
                f"character {char} is not allowed: no control characters other than tab and newline")
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None) or exc.__class__.__name__
    return where, isinstance(exc, _RefusedYAML), problem



def _read_text(path: Path, source_for_errors: str) -> str:
    """The file's text: a regular file of at most MAX_FILE_BYTES, UTF-8."""
    try:
        info = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        raise ScenarioError(source_for_errors, "file", str(path), "no such scenario file") from None
    except OSError as exc:  # too long a name, a symlink loop, no permission on a folder above it
        raise ScenarioError(source_for_errors, "file", str(path), f"cannot be read: {exc.strerror}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ScenarioError(source_for_errors, "file", str(path), "is a folder, not a scenario file")
    if not stat.S_ISREG(info.st_mode):
        raise ScenarioError(source_for_errors, "file", str(path),
                            "not a regular file (a device, a pipe or a socket); a scenario is a YAML file")
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(source_for_errors, "file", str(path), f"cannot be read: {exc.strerror}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(str(path), "<file>", f"more than {MAX_FILE_BYTES} bytes",
                            f"a scenario file is at most {MAX_FILE_BYTES // 2**20} MiB of YAML")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise ScenarioError(str(path), "<yaml>", f"byte 0x{raw[exc.start]:02x} at line {line}, column {column}",
                            "not UTF-8 text; a scenario must be a UTF-8 YAML file") from None


def _read_yaml(path: Path, source_for_errors: str) -> dict:
    text = _read_text(path, source_for_errors)
    try:
        data = _load_yaml(text)
    except yaml.YAMLError as exc:
        where, refused, problem = _yaml_problem(exc, text)
        raise ScenarioError(str(path), "<yaml>", where,
                            f"{'refused' if refused else 'not valid YAML'}: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(str(path), "<top level>", type(data).__name__, "a scenario must be a YAML mapping")
    return data
