"""The package's layout: no import circle between its modules, the science (``pipelines``) never imports
the services, no module over 600 lines (migrations excepted), no function over 120 lines.

Read from the source with ``ast`` (nothing is imported): every ``import`` counts, a function-local one
too, except those under ``if TYPE_CHECKING:`` for the import circles.  ``from pkg import name`` imports
``pkg.name`` where that is a module, else ``pkg``; relative imports are resolved against the importing
module's package.  Each failure lists every violation (cycle paths with file:line of each import,
file:line and length of each long function).
"""

from __future__ import annotations

import ast
import functools
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "phasecat"
#: the package's folders (the repository root is the package ``phasecat``)
FOLDERS = ("schemas", "pipelines", "services", "testing")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 120


@dataclass(frozen=True)
class Import:
    target: str       # a module of the package
    line: int
    type_only: bool   # under ``if TYPE_CHECKING:``


def _is_migration(path: Path) -> bool:
    return "migrations" in path.relative_to(ROOT).parts


@functools.cache
def module_files() -> dict[str, Path]:
    """Every module of the package: dotted name → file (migrations are loaded by path, not imported)."""
    out = {PACKAGE: ROOT / "__init__.py"}
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            if _is_migration(path):
                continue
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join((PACKAGE, *parts))] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool]]:
    """Every import statement anywhere in ``tree`` (functions, classes, branches), with whether it sits
    under ``if TYPE_CHECKING:`` (its ``else:`` branch runs, so it counts)."""
    stack: list[tuple[ast.AST, bool]] = [(tree, False)]
    while stack:
        node, type_only = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node, type_only
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend((child, True) for child in node.body)
            stack.extend((child, type_only) for child in node.orelse)
            continue
        stack.extend((child, type_only) for child in ast.iter_child_nodes(node))


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> list[Import]:
    """The package modules that module ``name`` (file ``path``) imports."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    out: list[Import] = []
    for node, type_only in _import_nodes(_tree(path)):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                targets.append(sub if sub in modules else base)
        for target in targets:
            # ``import a.b.c`` names a.b.c; a name that is not a module of the package is left out
            while target and target not in modules:
                if not target.startswith(PACKAGE + ".") and target != PACKAGE:
                    target = ""
                    break
                target = target.rpartition(".")[0]
            if target and target != name:
                out.append(Import(target, node.lineno, type_only))
    return out


@functools.cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


@functools.cache
def import_graph() -> tuple[dict[str, Path], dict[str, list[Import]]]:
    modules = module_files()
    return modules, {name: imports_of(name, path, modules) for name, path in modules.items()}


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative): the components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        components.append(sorted(component))
    return components


def _shortest_cycle(start: str, graph: dict[str, set[str]], members: set[str]) -> list[str]:
    """The shortest import path from ``start`` back to itself inside one component."""
    previous: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for child in sorted(graph[node] & members):
            if child == start:
                path = [node]
                while path[-1] != start:
                    path.append(previous[path[-1]])
                return [*reversed(path), start]
            if child not in previous:
                previous[child] = node
                queue.append(child)
    return [start]


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_no_import_circle_between_modules() -> None:
    modules, imports = import_graph()
    graph = {name: {i.target for i in found if not i.type_only} for name, found in imports.items()}
    report = []
    for component in strongly_connected(graph):
        members = set(component)
        cycle = _shortest_cycle(component[0], graph, members)
        steps = []
        for a, b in zip(cycle, cycle[1:], strict=False):
            lines = sorted({i.line for i in imports[a] if i.target == b and not i.type_only})
            steps.append(f"    {a} ({_rel(modules[a])}:{','.join(map(str, lines))}) imports {b}")
        report.append(f"  circle of {len(component)} modules: {', '.join(component)}\n"
                      f"  for example {' -> '.join(cycle)}:\n" + "\n".join(steps))
    assert not report, "import circles between modules of phasecat:\n" + "\n".join(report)


def test_the_science_never_imports_the_services() -> None:
    modules, imports = import_graph()
    science, services = f"{PACKAGE}.pipelines", f"{PACKAGE}.services"
    found = [
        f"  {_rel(modules[name])}:{i.line} {name} imports {i.target}{' (under TYPE_CHECKING)' if i.type_only else ''}"
        for name in sorted(imports)
        if name == science or name.startswith(science + ".")
        for i in sorted(imports[name], key=lambda i: i.line)
        if i.target == services or i.target.startswith(services + ".")
    ]
    assert not found, "pipelines/ imports from services/:\n" + "\n".join(found)


def test_no_module_over_600_lines() -> None:
    long = []
    for path in module_files().values():
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_MODULE_LINES:
            long.append((n, _rel(path)))
    assert not long, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(
        f"  {p}: {n} lines" for n, p in sorted(long, reverse=True))


def _functions(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield prefix + node.name, node
            yield from _functions(node, f"{prefix}{node.name}.<locals>.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def test_no_function_over_120_lines() -> None:
    long = []
    for path in module_files().values():
        for qualname, node in _functions(_tree(path)):
            n = (node.end_lineno or node.lineno) - node.lineno + 1
            if n > MAX_FUNCTION_LINES:
                long.append(f"  {_rel(path)}:{node.lineno} {qualname}: {n} lines")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (def to last line):\n" + "\n".join(long)
