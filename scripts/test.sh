#!/usr/bin/env bash
# Run the test suite: prepare the environment (scripts/setup.sh), then `python -m pytest test/ -q` from the
# repository root. Arguments go to pytest; when one names tests (a path with "/", a .py file, or a
# node id with "::"), only those run instead of all of test/:
#   ./scripts/test.sh                                  # everything
#   ./scripts/test.sh -x -k codec                      # everything, filtered
#   ./scripts/test.sh test/test_package_build.py -x    # one file
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=setup.sh
. "$repo/scripts/setup.sh"
cd "$repo"
targets=(test/)
for arg in "$@"; do
  case "$arg" in
    -*) ;;
    */*|*.py|*::*) targets=(); break ;;
  esac
done
exec python -m pytest "${targets[@]}" -q "$@"
