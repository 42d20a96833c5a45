"""The package's layers, read from its source: every import (module level and inside
functions) parsed with ``ast``; no import circle, and the core never imports a front end or
the harness; and every module and function stays small."""

from __future__ import annotations

import ast
from pathlib import Path

from arm_testbed import paths

PKG = paths.ROOT / "arm_testbed"
#: The core: what the harness and the front ends are built on.
CORE = ("model", "plant", "control", "synthesis", "sim", "telemetry")
#: What the core must not import: the front ends and the harness between them.
ABOVE_CORE = ("arm_testbed.commands", "arm_testbed.experiments", "arm_testbed.api",
              "arm_testbed.gym_env", "arm_testbed.harness")


def _name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _known(name: str) -> str | None:
    """The package module that ``import name`` loads last (a name inside a module: it)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def imports(module: str) -> set[str]:
    """The package modules ``module`` imports anywhere in its source."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str | None] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {_known(a.name) for a in node.names if a.name.startswith("arm_testbed")}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            if base == "arm_testbed" or base.startswith("arm_testbed."):
                for a in node.names:  # a submodule by name, else a name in the module
                    full = f"{base}.{a.name}"
                    found.add(full if full in MODULES else _known(base))
    found.discard(None)
    found.discard(module)
    return found  # type: ignore[return-value]


GRAPH = {m: imports(m) for m in MODULES}


def _cycles() -> list[list[str]]:
    """The graph's strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return out


def test_the_import_parser_sees_function_level_and_relative_imports():
    assert "arm_testbed.sim.reference_loop" in GRAPH["arm_testbed.sim.episode"]  # in a function
    assert "arm_testbed.harness.setup" in GRAPH["arm_testbed.commands.runner"]
    assert "arm_testbed.version" in GRAPH["arm_testbed"]


def test_no_import_circle():
    assert _cycles() == []


def test_the_core_imports_no_front_end_and_no_harness():
    bad = sorted(f"{m} imports {d}" for m, deps in GRAPH.items()
                 if m.split(".")[1:2] and m.split(".")[1] in CORE
                 for d in deps if any(d == a or d.startswith(a + ".") for a in ABOVE_CORE))
    assert bad == []


#: Size limits of a module (lines) and of a function (lines, decorators excluded); compiled
#: kernels (``@njit``) are exempt: numba inlines nothing across a call it cannot see.
MODULE_LINES, FUNCTION_LINES = 500, 80


def _compiled(node: ast.AST) -> bool:
    return any("njit" in ast.unparse(d) for d in getattr(node, "decorator_list", ()))


def test_modules_and_functions_stay_small():
    too_long = []
    for module, path in MODULES.items():
        text = path.read_text(encoding="utf-8")
        if text.count("\n") > MODULE_LINES:
            too_long.append(f"{module}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _compiled(node):
                lines = node.end_lineno - node.lineno + 1
                if lines > FUNCTION_LINES:
                    too_long.append(f"{module}.{node.name}: {lines} lines")
    assert not too_long, too_long
