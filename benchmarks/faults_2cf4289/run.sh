#!/usr/bin/env bash
# test/test_faults.py against commit 2cf4289 (the node layer before issue 14), to show that each test fails
# on the gap it covers there. 2cf4289 lacks the hooks the tests inject faults with, so this applies
# hooks.patch (SERL_ROS_FAULT and its call sites, and test plumbing without behaviour: a RunKey that signs
# nothing, RunDir.previous_checkpoint as a name, codec.status_name, an ignored control `id`) to a temporary
# worktree, copies this tree's test_faults.py, nodesys.py, conftest.py and run_two_hosts.sh into it, and runs
# each test alone (one at a time: 2 cores). Uses this repository's venv (a directory of links to it, with
# its own requirements stamp: 2cf4289's requirements.txt is a subset of this one's, same pins).
#
#   benchmarks/faults_2cf4289/run.sh [TEST_NAME ...]     # default: every test in test_faults.py
#
# Prints one line per test: PASSED or FAILED, seconds, and the last assertion/failure line; the logs stay in
# $OUT (default /tmp/faults_2cf4289). Removes the worktree at the end.
set -uo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out="${OUT:-/tmp/faults_2cf4289}"; wt="$(mktemp -d)/wt2cf"
mkdir -p "$out"
git -C "$repo" worktree add --detach "$wt" 2cf4289 >/dev/null 2>&1 || { echo "git worktree add failed"; exit 1; }
trap 'git -C "$repo" worktree remove --force "$wt" >/dev/null 2>&1; rm -rf "$(dirname "$wt")"' EXIT
git -C "$wt" apply "$repo/benchmarks/faults_2cf4289/hooks.patch" || { echo "hooks.patch does not apply"; exit 1; }
cp "$repo"/test/{test_faults.py,nodesys.py,conftest.py,run_two_hosts.sh} "$wt/test/"
mkdir "$wt/.venv"
for e in "$repo"/.venv/*; do
  case "$(basename "$e")" in .serl_ros_requirements.sha256|COLCON_IGNORE) ;; *) ln -s "$e" "$wt/.venv/$(basename "$e")" ;; esac
done
cd "$wt"
# shellcheck disable=SC1091
. .venv/bin/activate && SERL_ROS_QUIET=1 . scripts/setup.sh || { echo "setup.sh failed in the worktree"; exit 1; }
tests=("$@")
if ((${#tests[@]} == 0)); then
  mapfile -t tests < <(grep -oP '^def \Ktest_\w+' test/test_faults.py)
fi
for t in "${tests[@]}"; do
  start=$(date +%s)
  timeout 900 python -m pytest -q -x -p no:cacheprovider "test/test_faults.py::$t" > "$out/$t.log" 2>&1
  rc=$?
  secs=$(( $(date +%s) - start ))
  if ((rc == 0)); then res=PASSED; elif grep -q " skipped" "$out/$t.log"; then res=SKIPPED; else res=FAILED; fi
  why=$(grep -E '^E  |Failed: ' "$out/$t.log" | head -2 | tr -s ' ' | cut -c1-220 | paste -sd' ' -)
  printf '%-8s %4ss  %s  %s\n' "$res" "$secs" "$t" "$why"
done
