"""The house's walls (DESIGN.md), read from every import of the package, function-level ones included.

Data flows one way: cli -> sweep -> app -> (trial, sim | hardware, record, report) -> robot, perception ->
geometry, config. This test fails on any import cycle between wiper_sim modules, on an import that runs up a
layer or across a wall the design forbids, and on any module over 600 lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "wiper_sim"
MAX_LINES = 600

# layer -> the wiper_sim layers it must not import (a layer is the first name under wiper_sim: a sub-package,
# or a top-level module such as config or geometry).
FORBIDDEN = {
    "geometry": {"*"},
    "config": {"*"},
    "robot": {"perception", "trial", "sim", "hardware", "record", "app", "sweep", "report", "cli"},
    "perception": {"*"},  # but geometry: see ALLOWED
    "trial": {"sim", "hardware", "record", "sweep", "app", "cli", "report"},
    "sim": {"trial", "hardware", "record", "sweep", "app", "cli", "report"},
    "hardware": {"sim", "trial", "record", "sweep", "app", "cli", "report"},
    "record": {"sim", "trial", "hardware", "sweep", "app", "cli", "report"},
    "report": {"app", "sweep", "cli", "hardware", "record"},
    "app": {"sweep", "cli"},
    "sweep": {"cli"},
}
ALLOWED = {"perception": {"geometry"}, "geometry": set(), "config": set()}
# Third-party packages a layer must not import.
FORBIDDEN_EXTERNAL = {
    "perception": {"mujoco", "dm_control", "yaml", "matplotlib"},
    "trial": {"mujoco"},
    "robot": {"mujoco"},
    "hardware": {"mujoco"},
    "record": {"mujoco"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(module: str, path: Path) -> tuple[set[str], set[str]]:
    """(wiper_sim modules, top-level third-party names) that `module` imports anywhere in its file."""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    internal, external = set(), set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else [])) \
                if node.level else (node.module or "")
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        for name in names:
            if name.split(".")[0] != "wiper_sim":
                external.add(name.split(".")[0])
                continue
            parts = name.split(".")
            while parts and ".".join(parts) not in MODULES:  # `from pkg import name`: the longest module
                parts.pop()
            target = ".".join(parts)
            if target and target != module:
                internal.add(target)
    return internal, external


GRAPH, EXTERNAL = {}, {}
for _name, _path in MODULES.items():
    GRAPH[_name], EXTERNAL[_name] = _imports(_name, _path)


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(root: str) -> None:
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = counter[0]; counter[0] += 1; stack.append(root); on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]; counter[0] += 1
                    stack.append(child); on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop(); on_stack.discard(member); component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(sorted(component))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return out


def test_the_reader_sees_the_whole_package():
    assert {"wiper_sim.cli", "wiper_sim.app.twin", "wiper_sim.perception.normal", "wiper_sim.sim.backend",
            "wiper_sim.record", "wiper_sim.sweep"} <= set(MODULES)
    assert "wiper_sim.sim.backend" in GRAPH["wiper_sim.app.twin"]  # a module-level import is seen
    assert "wiper_sim.report.video" in GRAPH["wiper_sim.app.twin"]  # and a function-level one


def test_the_checks_catch_what_they_are_for():
    """The cycle finder and the layer rule on a made-up graph, so a broken checker cannot pass the real one."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert "sim" in FORBIDDEN["trial"] and "mujoco" in FORBIDDEN_EXTERNAL["hardware"]


def test_no_import_cycle():
    assert _cycles(GRAPH) == []


def _violations() -> list[str]:
    out = []
    for module, targets in sorted(GRAPH.items()):
        layer = _layer(module)
        banned = FORBIDDEN.get(layer, set())
        for target in sorted(targets):
            other = _layer(target)
            if other == layer:
                continue
            if ("*" in banned and other not in ALLOWED.get(layer, set())) or other in banned:
                out.append(f"{module} imports {target}")
        for name in sorted(EXTERNAL[module] & FORBIDDEN_EXTERNAL.get(layer, set())):
            out.append(f"{module} imports {name}")
    return out


def test_no_import_crosses_a_wall():
    assert _violations() == []


def test_only_sim_and_app_touch_mujoco():
    users = sorted(m for m, ext in EXTERNAL.items() if "mujoco" in ext)
    assert users and all(_layer(m) in ("sim", "app") for m in users), users


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_is_small(module):
    lines = MODULES[module].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_LINES, f"{MODULES[module]} has {lines} lines (at most {MAX_LINES})"
