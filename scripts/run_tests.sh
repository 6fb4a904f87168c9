#!/usr/bin/env bash
# Set up/refresh the environment (scripts/setup_env.sh), then run the test suite.
# usage: bash scripts/run_tests.sh [pytest args...]   e.g. -k set_target -x, or a test file
set -euo pipefail
# shellcheck source=scripts/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
bash "$SOFTARM_ROOT/scripts/setup_env.sh"
softarm_activate
cd "$SOFTARM_ROOT"
# No path given: pytest.ini's testpaths (tests/). A path given: just that. Three workers (each its
# own ROS_DOMAIN_ID) whole files each, so a module's shared rig stays in one worker;
# three on two cores, since graph tests mostly wait on DDS and sim time (two kept 1.4 cores busy).
# SOFTARM_TEST_WORKERS=0 runs in this process (pdb, -s), a later -n overrides it.
exec python -m pytest -q -n "${SOFTARM_TEST_WORKERS:-3}" --dist loadfile "$@"
