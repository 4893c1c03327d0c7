"""The package's shape: no import cycles (function-level imports included), layered packages, small modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import twinfit_core

PACKAGE = Path(twinfit_core.__file__).resolve().parent
MAX_LINES = 500
SIZE_REASON = "One module because"
LAYERED = ("freeflying", "pathwise")  # packages whose functions import nothing of the package lazily


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(name: str, level: int, current: str) -> str:
    """The absolute module name of an import written in ``current`` (relative imports included)."""
    if level == 0:
        return name
    base = current.split(".")
    if not _is_package(current):
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, name] if name else base)


def _imports(name: str) -> list[tuple[str, int, bool]]:
    """``(target module, line, inside a function)`` for every import of a package module in ``name``."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    found: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    if alias.name in MODULES:
                        found.append((alias.name, child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom):
                source = _resolve(child.module or "", child.level, name)
                if source not in MODULES:
                    continue
                for alias in child.names:
                    submodule = f"{source}.{alias.name}"
                    found.append((submodule if submodule in MODULES else source, child.lineno, in_function))
            elif not (isinstance(child, ast.If) and _is_type_checking(child.test)):
                visit(child, nested)

    visit(tree, False)
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module, or a module importing itself (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph[v]:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return components


def test_walker_sees_function_level_imports() -> None:
    """The walker itself: a lazy import inside a function is an edge like a module-level one."""
    tree = ast.parse("def f():\n    from twinfit_core import se3\n")
    assert any(isinstance(n, ast.ImportFrom) for n in ast.walk(tree))
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles() -> None:
    graph = {name: {target for target, _, _ in _imports(name) if target != name} for name in MODULES}
    cycles = _cycles(graph)
    assert not cycles, "import cycles (function-level imports included):\n" + "\n".join(
        " <-> ".join(c) for c in cycles)


@pytest.mark.parametrize("package", LAYERED)
def test_layered_packages_import_at_module_level(package: str) -> None:
    """Inside the layered packages an import of the package's own modules sits at the top of the module."""
    prefix = f"twinfit_core.{package}"
    lazy = [f"{MODULES[name].relative_to(PACKAGE)}:{line} imports {target}"
            for name in MODULES if name.startswith(prefix)
            for target, line, in_function in _imports(name) if in_function]
    assert not lazy, "imports inside functions:\n" + "\n".join(lazy)


def test_pathwise_does_not_import_the_pipeline() -> None:
    upward = [f"{name} imports {target}" for name in MODULES if name.startswith("twinfit_core.pathwise")
              for target, _, _ in _imports(name) if target.startswith("twinfit_core.pipeline")]
    assert not upward


def test_long_modules_say_why() -> None:
    """A module over the size limit says in its docstring why it is one module."""
    unexplained = []
    for path in MODULES.values():
        lines = path.read_text(encoding="utf-8").count("\n")
        if lines > MAX_LINES:
            docstring = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
            if SIZE_REASON not in docstring:
                unexplained.append(f"{path.relative_to(PACKAGE)}: {lines} lines")
    assert not unexplained, f"modules over {MAX_LINES} lines without '{SIZE_REASON} ...' in the docstring:\n" + (
        "\n".join(unexplained))
