"""The source tree's shape: the layers import only downwards, no import circle, small files, short signatures."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "hrlctf"

# Each part of the package and the parts it may import. ``registration`` and the package root are leaves.
ALLOWED: dict[str, set[str]] = {
    "game": set(),
    "envs": {"game"},
    "rl": {"game", "envs"},
    "players": {"game", "envs", "rl"},
    "experiments": {"game", "envs", "rl", "players"},
    "nodes": {"game"},
    "sim3d": {"game", "envs", "rl", "players", "nodes"},
    "cli": {"game", "envs", "rl", "players", "experiments", "sim3d", "nodes"},
}
LEAVES = {"", "registration", "progress", "atomic_file"}  # hrlctf/__init__.py (the version), the Gymnasium
# registration, progress, atomic_file (files written whole or not at all)
MAX_LINES = 600
MAX_PARAMS = 12


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(["hrlctf", *parts])] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _imports(name: str) -> set[str]:
    """The hrlctf modules ``name`` imports anywhere in its body (module level or inside functions)."""
    tree = ast.parse(MODULES[name].read_text())
    package = name if _is_package(name) else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in MODULES]
            # ``from pkg import submodule`` depends on the submodule; ``from pkg import name`` on pkg itself
            targets = subs + ([mod] if len(subs) < len(node.names) else [])
        for t in targets:
            while t and t not in MODULES:
                t = t.rpartition(".")[0]
            if t.startswith("hrlctf") and t != name:
                found.add(t)
    return found


def _part(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_layers_import_only_downwards():
    wrong = []
    for name in MODULES:
        part = _part(name)
        for dep in _imports(name):
            other = _part(dep)
            if other == part or other in LEAVES:
                continue
            if part in LEAVES or other not in ALLOWED.get(part, set()):
                wrong.append(f"{name} imports {dep}")
    assert not wrong, "\n".join(wrong)


def test_no_import_circle():
    graph = {name: _imports(name) for name in MODULES}
    state: dict[str, int] = {}
    stack: list[str] = []
    circles: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                circles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    assert not circles, "\n".join(circles)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_source_files_are_small(name):
    lines = MODULES[name].read_text().count("\n")
    assert lines <= MAX_LINES, f"{MODULES[name]} has {lines} lines (at most {MAX_LINES})"


def _is_kernel(fn: ast.FunctionDef) -> bool:
    """A numba kernel: decorated with ``njit``, or a ``prange`` loop compiled by ``game.jit.serial_and_parallel``."""
    return any("jit" in ast.unparse(d) for d in fn.decorator_list) or any(
        isinstance(n, ast.Call) and ast.unparse(n.func) == "prange" for n in ast.walk(fn))


def test_signatures_are_short_outside_numba_kernels():
    long = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _is_kernel(node):
                a = node.args
                n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) \
                    + (a.kwarg is not None)
                if a.args and a.args[0].arg in ("self", "cls"):
                    n -= 1
                if n > MAX_PARAMS:
                    long.append(f"{path}:{node.lineno} {node.name} has {n} parameters")
    assert not long, "\n".join(long)
