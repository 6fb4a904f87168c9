"""The architecture's rules, checked on the code: the dependency graph (scripts/dep_graph.py: no
forbidden arrow, no import cycle, docs/DESIGN.md's graph current) and the size limits (no file
over 400 lines outside tests, no function over 60 lines). Pure ast, no imports of the packages."""

from __future__ import annotations

import ast
import importlib.util
import sys
import textwrap
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parent.parent
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60

# Today's offenders, while their splits are under way. This list may only shrink: a new entry
# needs the code split instead. An entry that no longer offends is reported (a warning) so it is
# taken out.
FILE_ALLOWLIST: set[str] = set()
FUNCTION_ALLOWLIST: set[str] = set()


def _load_dep_graph():
    spec = importlib.util.spec_from_file_location("dep_graph", REPO / "scripts" / "dep_graph.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("dep_graph", module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return sys.modules["dep_graph"]


dep_graph = _load_dep_graph()


@pytest.fixture(scope="module")
def imports():
    return dep_graph.collect(REPO)[1]


# --- the dependency graph -------------------------------------------------------------------------


def test_no_forbidden_imports(imports):
    assert dep_graph.forbidden(imports) == []


def test_no_import_cycles(imports):
    assert dep_graph.cycles(imports) == []


def test_design_graph_is_current(imports):
    text = (REPO / dep_graph.DESIGN).read_text(encoding="utf-8")
    assert dep_graph.replace_section(text, dep_graph.render(imports)) == text, (
        "docs/DESIGN.md's package dependency graph is stale: run python3 scripts/dep_graph.py"
    )


def test_graph_sees_the_tree(imports):
    """The scan reaches every package: a broken glob would pass the rules above vacuously."""
    packages = {dep_graph.package(imp.importer) for imp in imports}
    assert {"softarm_learner", "softarm_sim", "softarm_drivers", "softarm_bringup"} <= packages
    assert any(imp.target.startswith("softarm_core.") for imp in imports)


# --- the checker itself, on a synthetic tree ------------------------------------------------------


def _tree(root: Path, files: dict[str, str]) -> Path:
    for name, body in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(body), encoding="utf-8")
    return root


SYNTHETIC = {
    "softarm_sim/softarm_sim/__init__.py": "",
    "softarm_sim/softarm_sim/pcc.py": "X = 1\n",
    "softarm_cpg/softarm_cpg/__init__.py": "",
    "softarm_cpg/softarm_cpg/cpg_node.py": "def main():\n    pass\n",
    "softarm_cpg/softarm_cpg/runner.py": "from .cpg_node import main\n",  # own package's node: allowed
    "softarm_drivers/softarm_drivers/__init__.py": "",
    "softarm_drivers/softarm_drivers/emulators/__init__.py": "",
    "softarm_drivers/softarm_drivers/emulators/rig.py": "from softarm_sim.pcc import X\n",  # allowed
    "softarm_learner/softarm_learner/__init__.py": "",
    "softarm_learner/softarm_learner/typed.py": """\
        from typing import TYPE_CHECKING
        if TYPE_CHECKING:
            from softarm_sim import pcc  # never runs: not an arrow
        """,
    "docs/DESIGN.md": f"# design\n\n{dep_graph.BEGIN}\n{dep_graph.END}\n\nrest\n",
}


def test_checker_finds_forbidden_imports(tmp_path):
    root = _tree(
        tmp_path,
        {
            **SYNTHETIC,
            "softarm_learner/softarm_learner/bad.py": """\
                def later():
                    from softarm_sim import pcc  # inside a function still counts
                    return pcc
                """,
            "softarm_drivers/softarm_drivers/backend.py": "import softarm_sim.pcc\n",
            "softarm_sim/softarm_sim/uses_node.py": "from softarm_cpg.cpg_node import main\n",
        },
    )
    _, imports = dep_graph.collect(root)
    broken = dep_graph.forbidden(imports)
    assert len(broken) == 3, broken
    assert any("softarm_learner.bad imports softarm_sim.pcc" in line for line in broken)
    assert any("softarm_drivers.backend imports softarm_sim.pcc" in line for line in broken)
    assert any("softarm_sim.uses_node imports softarm_cpg.cpg_node" in line for line in broken)
    assert dep_graph.main(["--check", "--root", str(root)]) == 1


def test_checker_finds_cycles(tmp_path):
    root = _tree(
        tmp_path,
        {
            **SYNTHETIC,
            "softarm_sim/softarm_sim/arm.py": "from . import calibration\n",
            "softarm_sim/softarm_sim/calibration.py": "from .plant import P\n",
            "softarm_sim/softarm_sim/plant.py": "from softarm_sim.arm import A\n",
        },
    )
    _, imports = dep_graph.collect(root)
    assert dep_graph.cycles(imports) == [["softarm_sim.arm", "softarm_sim.calibration", "softarm_sim.plant"]]
    assert dep_graph.forbidden(imports) == []


def test_check_flags_a_stale_graph_until_written(tmp_path, capsys):
    root = _tree(tmp_path, SYNTHETIC)
    assert dep_graph.main(["--check", "--root", str(root)]) == 1
    assert "stale" in capsys.readouterr().err
    assert dep_graph.main(["--root", str(root)]) == 0
    text = (root / dep_graph.DESIGN).read_text(encoding="utf-8")
    assert "softarm_drivers --" in text and "softarm_learner" not in text  # the TYPE_CHECKING import
    assert text.startswith("# design\n\n") and text.endswith("\n\nrest\n")
    assert dep_graph.main(["--check", "--root", str(root)]) == 0


# --- size limits ----------------------------------------------------------------------------------


def _source_files() -> list[Path]:
    """Every Python file outside tests: the packages' runtime code, launch files, scripts, benchmarks."""
    patterns = ("softarm_*/**/*.py", "benchmarks/**/*.py", "scripts/**/*.py")
    return sorted({p for pattern in patterns for p in REPO.glob(pattern) if "test" not in p.relative_to(REPO).parts})


def _functions(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield prefix + node.name, node
            yield from _functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def _offenders() -> tuple[dict[str, int], dict[str, int]]:
    files, functions = {}, {}
    for path in _source_files():
        rel = path.relative_to(REPO).as_posix()
        text = path.read_text(encoding="utf-8")
        if (n := len(text.splitlines())) > MAX_FILE_LINES:
            files[rel] = n
        for name, node in _functions(ast.parse(text, filename=rel)):
            if (n := node.end_lineno - node.lineno + 1) > MAX_FUNCTION_LINES:
                functions[f"{rel}::{name}"] = n
    return files, functions


def test_size_limits():
    files, functions = _offenders()
    new_files = {f: n for f, n in files.items() if f not in FILE_ALLOWLIST}
    new_functions = {f: n for f, n in functions.items() if f not in FUNCTION_ALLOWLIST}
    assert not new_files, f"files over {MAX_FILE_LINES} lines (split them): {new_files}"
    assert not new_functions, f"functions over {MAX_FUNCTION_LINES} lines (split them): {new_functions}"
    fixed = sorted((FILE_ALLOWLIST - files.keys()) | (FUNCTION_ALLOWLIST - functions.keys()))
    if fixed:
        warnings.warn(f"no longer over the limit, take them off the allowlist: {fixed}", stacklevel=1)


def test_size_check_sees_the_tree():
    paths = {p.relative_to(REPO).as_posix() for p in _source_files()}
    assert "softarm_core/softarm_core/layout.py" in paths and "scripts/dep_graph.py" in paths
    assert not any("/test/" in p or p.startswith("tests/") for p in paths)
