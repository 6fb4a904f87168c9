#!/usr/bin/env bash
# Run the pure-Python unit tests on the Ubuntu 24.04 floor: noble's Python 3.12 (the one ROS 2
# Jazzy runs on there) with noble's numeric stack (numpy 1.26.4, scipy 1.11.4;
# requirements-ubuntu2404.txt says which pins differ from apt and why), in a venv of its own,
# .venv-floor/.
#
# The ROS 2 wheels .venv uses are cp311 only, so this venv has no ROS: the floor covers the
# ROS-free tests. What needs rclpy is tested on 3.11 by scripts/run_tests.sh.
#
#   1. .venv-floor/ (Python 3.12 -m venv) with requirements-ubuntu2404.txt, wheels only; pip runs
#      again only when that file changes (stamp in the venv), the venv is made anew when it is
#      not a 3.12 one;
#   2. the tests: `pytest -m unit` over every package's test/ (pytest.ini's unit marker), less
#      the files that need ROS: a test file is left out when it, its conftest.py or a repo module
#      it imports at module level (transitively) imports rclpy, a *_msgs/*_srvs package,
#      softarm_interfaces, launch, ... The floor venv has no ROS, so they could not even load.
#      The list of what was left out, and why, is printed.
#
# usage: bash scripts/test_floor.sh [pytest args...]     e.g. -x, -k pcc, -q
# env:   PYTHON=<a Python 3.12> (default: python3.12 if it runs, else pyenv's newest 3.12.x)
#        SOFTARM_FLOOR_VENV=<path> (default .venv-floor)
set -euo pipefail
# shellcheck source=scripts/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
VENV="${SOFTARM_FLOOR_VENV:-$SOFTARM_ROOT/.venv-floor}"
REQ="$SOFTARM_ROOT/requirements-ubuntu2404.txt"
FLOOR_PY_VERSION="3.12"
log() { printf '[test_floor] %s\n' "$*"; }
die() { printf '[test_floor] ERROR: %s\n' "$*" >&2; exit 1; }

# True when "$1" runs and is Python $FLOOR_PY_VERSION.
is_floor_python() {
  "$1" -c "import sys; sys.exit(f'{sys.version_info[0]}.{sys.version_info[1]}' != '$FLOOR_PY_VERSION')" 2>/dev/null
}

# The interpreter: $PYTHON, else python3.12 on PATH, else pyenv's (a pyenv shim for a version
# that is installed but not selected is on PATH and fails, hence the check that it runs).
find_python() {
  if [ -n "${PYTHON:-}" ]; then
    is_floor_python "$PYTHON" || die "PYTHON=$PYTHON is not a working Python $FLOOR_PY_VERSION"
    echo "$PYTHON"
    return
  fi
  local cand
  for cand in "python$FLOOR_PY_VERSION" $(ls -d "${PYENV_ROOT:-$HOME/.pyenv}/versions/$FLOOR_PY_VERSION".*/bin/python"$FLOOR_PY_VERSION" 2>/dev/null | sort -rV); do
    if is_floor_python "$cand"; then
      echo "$cand"
      return
    fi
  done
  die "no Python $FLOOR_PY_VERSION found (Ubuntu 24.04: apt install python3.12-venv; or set PYTHON=/path/to/python3.12)"
}

# One install at a time per venv (several shells may run this at once).
if command -v flock >/dev/null; then
  exec 9>"${TMPDIR:-/tmp}/softarm-floor-$(printf '%s' "$VENV" | sha256sum | cut -c1-12).lock"
  flock 9
fi

# --- 1. the floor venv ------------------------------------------------------------------------
if ! { [ -x "$VENV/bin/python" ] && [ "$(cat "$VENV/.softarm_path" 2>/dev/null)" = "$VENV" ] \
       && is_floor_python "$VENV/bin/python"; }; then
  PY="$(find_python)"
  log "creating $VENV with $PY ($("$PY" -V))"
  rm -rf "$VENV"
  "$PY" -m venv "$VENV" || die "venv creation failed (Debian: apt install python3.12-venv)"
  echo "$VENV" > "$VENV/.softarm_path"
fi
VPY="$VENV/bin/python"
req_hash="$(sha256sum "$REQ" | cut -d' ' -f1)"
if [ "$(cat "$VENV/.softarm_requirements.sha256" 2>/dev/null)" != "$req_hash" ]; then
  log "installing $(basename "$REQ") into $VENV"
  # Wheels only: the point is the released binaries of these versions, not a local build.
  # (the filter drops the warnings some pip configs print about missing local indexes)
  "$VPY" -m pip install --disable-pip-version-check -q --only-binary=:all: -r "$REQ" 2>&1 \
    | { grep -v "^WARNING: Location 'file:.*' is ignored: it is neither a file nor a directory" || true; }
  [ "${PIPESTATUS[0]}" = 0 ] || die "pip install -r $REQ failed"
  echo "$req_hash" > "$VENV/.softarm_requirements.sha256"
fi
"$VPY" -c 'import platform, numpy, scipy, matplotlib
print(f"[test_floor] Python {platform.python_version()}, numpy {numpy.__version__}, scipy {scipy.__version__}, "
      f"matplotlib {matplotlib.__version__}")'

# --- 2. the ROS-free unit tests -----------------------------------------------------------------
cd "$SOFTARM_ROOT"
mapfile -t FILES < <("$VPY" - <<'PY'
"""Print the package test files that can run without ROS; report the others on stderr."""
import ast
import sys
from pathlib import Path

REPO = Path.cwd()
ROS_TOP = {"rclpy", "rcl_interfaces", "builtin_interfaces", "launch", "launch_ros", "ament_index_python",
           "softarm_interfaces", "rosbag2_py", "tf2_ros", "rosidl_runtime_py", "rpyutils"}


def is_ros(module: str) -> bool:
    top = module.split(".")[0]
    return top in ROS_TOP or top.endswith(("_msgs", "_srvs"))


def module_file(module: str) -> Path | None:
    """The repo source file of a softarm module (softarm_x.y -> softarm_x/softarm_x/y.py)."""
    parts = module.split(".")
    if not parts[0].startswith("softarm_"):
        return None
    base = REPO / parts[0] / Path(*parts)
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


class ModuleLevelImports(ast.NodeVisitor):
    """Imports that run when the module is imported (not those inside functions)."""

    def __init__(self, package: str) -> None:
        self.package, self.found = package, []

    def visit_FunctionDef(self, node):  # a function body runs later, if at all
        for d in node.decorator_list:
            self.visit(d)

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Import(self, node):
        self.found += [a.name for a in node.names]

    def visit_ImportFrom(self, node):
        if node.level:
            base = self.package.split(".")[: len(self.package.split(".")) - node.level + 1]
            mod = ".".join(base + ([node.module] if node.module else []))
        else:
            mod = node.module or ""
        self.found.append(mod)
        self.found += [f"{mod}.{a.name}" for a in node.names]  # `from pkg import submodule`


def imports(path: Path) -> list[str]:
    rel = path.relative_to(REPO)
    package = ".".join(rel.parts[1:-1]) if rel.parts[0].startswith("softarm_") and len(rel.parts) > 2 else ""
    v = ModuleLevelImports(package)
    v.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    return v.found


def ros_path(path: Path, seen: set[Path]) -> list[str] | None:
    """The import chain from ``path`` to a ROS module, or None."""
    if path in seen:
        return None
    seen.add(path)
    for module in imports(path):
        if is_ros(module):
            return [module]
        target = module_file(module)
        if target is None and not module.startswith("softarm_"):
            sibling = path.parent / f"{module.split('.')[0]}.py"  # a test's local helper
            target = sibling if sibling.is_file() else None
        if target is not None:
            chain = ros_path(target, seen)
            if chain is not None:
                return [module, *chain]
    return None


keep = []
for test in sorted(REPO.glob("softarm_*/test/test_*.py")):
    chain = None
    for conftest in (test.parent / "conftest.py", test.parent.parent / "conftest.py"):
        if chain is None and conftest.is_file():
            chain = ros_path(conftest, set())
            chain = chain and [f"{conftest.relative_to(REPO)}:", *chain]
    chain = chain or ros_path(test, set())
    if chain:
        print(f"[test_floor] not run (needs ROS): {test.relative_to(REPO)} -> {' -> '.join(chain)}", file=sys.stderr)
    else:
        keep.append(str(test.relative_to(REPO)))
print("\n".join(keep))
PY
)
[ "${#FILES[@]}" -gt 0 ] || die "no ROS-free test files found under softarm_*/test/"
log "running pytest -m unit on ${#FILES[@]} files"
# The packages as the sources (pytest.ini's pythonpath does this for pytest itself; this is for
# the subprocesses some tests start, e.g. `python -m softarm_experiment.cli`).
PYTHONPATH="$(printf '%s:' "$SOFTARM_ROOT"/softarm_*/)${PYTHONPATH:-}"
export PYTHONPATH
# -p no:cacheprovider: leave .pytest_cache to the main venv's runs.
exec "$VPY" -m pytest -p no:cacheprovider -m unit "${FILES[@]}" "$@"
