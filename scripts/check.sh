#!/usr/bin/env bash
# The static checks CI runs before the tests, and a developer runs before committing:
#   ruff check (lint), ruff format --check (formatting), mypy (types; files and strictness in
#   pyproject.toml), and the dependency graph's rules and docs/DESIGN.md's copy of it
#   (scripts/dep_graph.py --check; tests/test_architecture.py checks the same). Every check runs
#   even when one fails, so one pass shows everything to fix.
#
# usage: bash scripts/check.sh        (after scripts/setup_env.sh, which installs ruff and mypy)
# exit:  0 when all pass, 1 otherwise
set -uo pipefail
# shellcheck source=scripts/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
[ -x "$SOFTARM_VENV/bin/python" ] || { echo "[check] no .venv: run bash scripts/setup_env.sh first" >&2; exit 1; }
softarm_activate --venv-only
cd "$SOFTARM_ROOT"

failed=()
run() {
  printf '[check] %s\n' "$*"
  "$@" || failed+=("$*")
}
run ruff check .
run ruff format --check .
run mypy
run python scripts/dep_graph.py --check
if [ "${#failed[@]}" -gt 0 ]; then
  printf '[check] FAILED: %s\n' "${failed[@]}" >&2
  exit 1
fi
echo "[check] all passed"
