#!/usr/bin/env python3
"""The package dependency graph of softarm, generated from the imports, and the rules it must keep.

Every module of every ``softarm_*`` package (``softarm_x/softarm_x/**.py``: runtime code, not the
package's ``test/`` or ``setup.py``) is parsed with ``ast``; each import of a ``softarm_*`` module
is an arrow from the importer to that module. Imports inside functions count (they run when the
function does); imports under ``if TYPE_CHECKING:`` do not (they never run).

    python3 scripts/dep_graph.py            write the graph into docs/DESIGN.md (between the markers)
    python3 scripts/dep_graph.py --check    exit 1 when DESIGN.md's graph is stale or a rule is broken

The rules (tests/test_architecture.py runs them too): softarm_learner imports nothing from
softarm_sim (a learning workstation needs no simulator); softarm_drivers imports softarm_sim only
in its emulators; no module imports another package's node module (``*_node.py``: a node is an
executable, what others need from it belongs in a library module); no import cycle.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DESIGN = Path("docs/DESIGN.md")
BEGIN, END = "<!-- dep-graph:begin -->", "<!-- dep-graph:end -->"
PREFIX = "softarm_"


@dataclass(frozen=True)
class Import:
    """One import of a softarm module: ``importer`` (a module of the tree) needs ``target``."""

    importer: str  # e.g. softarm_learner.policy
    target: str  # a module of the tree, or the top-level name of one outside it (softarm_interfaces)
    path: Path  # the importer's file, relative to the root
    line: int
    lazy: bool  # inside a function: runs when it is called, not when the importer is imported

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"


def package(module: str) -> str:
    return module.split(".")[0]


def find_modules(root: Path) -> dict[str, Path]:
    """Module name -> file (relative to ``root``) of every softarm package's runtime code."""
    found: dict[str, Path] = {}
    for top in sorted(root.glob(f"{PREFIX}*/{PREFIX}*/__init__.py")):
        pkg_dir = top.parent
        if pkg_dir.name != pkg_dir.parent.name:
            continue  # softarm_x/softarm_x/ only
        for path in sorted(pkg_dir.rglob("*.py")):
            parts = path.relative_to(pkg_dir.parent).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path.relative_to(root)
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


class _ImportVisitor(ast.NodeVisitor):
    """Absolute names of what a module imports, with the line and whether it is inside a function."""

    def __init__(self, module: str, is_package: bool) -> None:
        self.module, self.is_package = module, is_package
        self.found: list[tuple[str, tuple[str, ...], int, bool]] = []  # (base, names, line, lazy)
        self._depth = 0

    def _function(self, node: ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda) -> None:
        self._depth += 1
        self.generic_visit(node)
        self._depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.found.append((alias.name, (), node.lineno, self._depth > 0))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = node.module or ""
        if node.level:  # relative: from the importer's package, up level - 1
            here = self.module.split(".") if self.is_package else self.module.split(".")[:-1]
            up = here[: len(here) - node.level + 1]
            base = ".".join([*up, base] if base else up)
        self.found.append((base, tuple(a.name for a in node.names), node.lineno, self._depth > 0))


def _resolve(name: str, modules: Mapping[str, Path]) -> str:
    """The module of the tree that ``name`` lies in (its longest prefix that is one), else its top level."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in modules:
            return candidate
    return parts[0]


def module_imports(module: str, path: Path, root: Path, modules: Mapping[str, Path]) -> Iterator[Import]:
    """The softarm imports of one module (``from pkg import sub`` counts as importing ``pkg.sub``)."""
    visitor = _ImportVisitor(module, path.name == "__init__.py")
    visitor.visit(ast.parse((root / path).read_text(encoding="utf-8"), filename=str(path)))
    for base, names, line, lazy in visitor.found:
        if not base.startswith(PREFIX):
            continue
        full = [f"{base}.{n}" for n in names if f"{base}.{n}" in modules]
        targets = full if full and len(full) == len(names) else [*full, base]
        for target in dict.fromkeys(_resolve(t, modules) for t in targets):
            if target != module:
                yield Import(module, target, path, line, lazy)


def collect(root: Path = REPO) -> tuple[dict[str, Path], list[Import]]:
    """Every module of the tree under ``root`` and every softarm import among them."""
    modules = find_modules(root)
    found = [imp for name, path in modules.items() for imp in module_imports(name, path, root, modules)]
    return modules, found


# --- the rules ------------------------------------------------------------------------------------


def _in_subpackage(module: str, sub: str) -> bool:
    return module == sub or module.startswith(sub + ".")


def forbidden(imports: Iterable[Import]) -> list[str]:
    """One line per import that breaks a rule of the module docstring."""
    broken = []
    for imp in imports:
        src, dst = package(imp.importer), package(imp.target)
        why = None
        if src == "softarm_learner" and dst == "softarm_sim":
            why = "softarm_learner must not depend on the simulator"
        elif (
            src == "softarm_drivers"
            and dst == "softarm_sim"
            and not _in_subpackage(imp.importer, "softarm_drivers.emulators")
        ):
            why = "softarm_drivers may use softarm_sim only in softarm_drivers/emulators/"
        elif imp.target.rsplit(".", 1)[-1].endswith("_node") and src != dst:
            why = "a node module is an executable: move what others need into a library module"
        if why:
            broken.append(f"{imp.where}: {imp.importer} imports {imp.target} ({why})")
    return broken


def cycles(imports: Iterable[Import]) -> list[list[str]]:
    """The import cycles among modules: each strongly connected component of more than one module,
    sorted (Tarjan's algorithm, iterative)."""
    graph: dict[str, set[str]] = defaultdict(set)
    for imp in imports:
        graph[imp.importer].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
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
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return sorted(found)


# --- the graph in DESIGN.md -----------------------------------------------------------------------


def _edge_label(edge: Sequence[Import]) -> str:
    """What qualifies an arrow: all of it from one subpackage, or all of it inside functions."""
    notes = []
    subs = {imp.importer.split(".")[1] for imp in edge if imp.importer.count(".") >= 2}
    if len(subs) == 1 and all(imp.importer.count(".") >= 2 for imp in edge):
        notes.append(f"{subs.pop()}/ only")
    if all(imp.lazy for imp in edge):
        notes.append("inside functions")
    return ", ".join(notes)


def render(imports: Iterable[Import]) -> str:
    """The generated section: a Mermaid flowchart of the packages, importer --> imported."""
    edges: dict[tuple[str, str], list[Import]] = defaultdict(list)
    for imp in imports:
        src, dst = package(imp.importer), package(imp.target)
        if src != dst:
            edges[(src, dst)].append(imp)
    lines = [
        BEGIN,
        "<!-- generated by scripts/dep_graph.py from the imports: edit the code, then run it -->",
        "```mermaid",
        "flowchart TD",
    ]
    for (src, dst), edge in sorted(edges.items()):
        label = _edge_label(edge)
        lines.append(f'    {src} -- "{label}" --> {dst}' if label else f"    {src} --> {dst}")
    lines += ["```", END]
    return "\n".join(lines)


def replace_section(text: str, section: str) -> str:
    """``text`` with what lies between the markers (the markers included) replaced by ``section``."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"{DESIGN} has no {BEGIN} ... {END} section")
    return text[:start] + section + text[end + len(END) :]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="fail when DESIGN.md is stale or a rule is broken")
    parser.add_argument("--root", type=Path, default=REPO, help="repository root (default: this checkout)")
    args = parser.parse_args(argv)
    _, imports = collect(args.root)
    problems = forbidden(imports) + [f"import cycle: {' -> '.join(c)}" for c in cycles(imports)]
    design = args.root / DESIGN
    text = design.read_text(encoding="utf-8")
    updated = replace_section(text, render(imports))
    if args.check:
        if updated != text:
            problems.append(f"{DESIGN}'s dependency graph is stale: run python3 scripts/dep_graph.py")
    elif updated != text:
        design.write_text(updated, encoding="utf-8")
        print(f"wrote the dependency graph into {DESIGN}")
    for problem in problems:
        print(problem, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
