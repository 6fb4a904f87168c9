#!/usr/bin/env bash
# The main job: set up whatever is missing, then run softarm-demo: train a policy if
# runs/policy/policy.npz is missing (softarm-experiment --quick --init workspace), bring up the simulated rig
# (four ROS 2 nodes on sim time), reproduce held-out targets through learner/set_target, learn
# one a little, and write runs/demo/ (summary.json, trajectories.npz, PNGs, bag/, logs/).
# usage: bash scripts/run_main.sh [softarm-demo options...]   e.g. --targets 8, --retrain, --help
set -euo pipefail
# shellcheck source=scripts/common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
bash "$SOFTARM_ROOT/scripts/setup_env.sh"
softarm_activate
cd "$SOFTARM_ROOT"
# (cwd is the repo root: the default policy is runs/policy/policy.npz, runs/policy-Nmodules/ for --modules N)
exec softarm-demo --out "$SOFTARM_ROOT/runs/demo" "$@"
