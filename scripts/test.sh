#!/usr/bin/env bash
# The project's test command: bring .venv up to date, lint, run every test of the workspace.
#
# Usage: bash scripts/test.sh [PYTEST_ARGS...]     (extra arguments go to pytest, e.g. tests/test_ros_smoke.py -x)
# Environment: GWNAV_SKIP_SLOW=1 deselects tests marked `slow`.
# Exit code: 0 only when setup, ruff and pytest all pass; pytest's "no tests collected" (5) counts as failure.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
start=$SECONDS

bash scripts/setup.sh
py="$root/.venv/bin/python"

echo "test: ruff check ros_ws/src tests"
ruff_rc=0
"$py" -m ruff check ros_ws/src tests || ruff_rc=$?

pytest_args=()
if [ "${GWNAV_SKIP_SLOW:-0}" = 1 ]; then pytest_args+=(-m "not slow"); fi
echo "test: pytest ${pytest_args[*]} $*"
pytest_rc=0
"$py" -m pytest "${pytest_args[@]}" "$@" || pytest_rc=$?
if [ "$pytest_rc" = 5 ]; then
  echo "test: pytest collected no tests" >&2
fi

elapsed=$((SECONDS - start))
if [ "$ruff_rc" = 0 ] && [ "$pytest_rc" = 0 ]; then
  echo "test: PASSED (ruff ok, pytest ok) in ${elapsed} s"
  exit 0
fi
echo "test: FAILED (ruff exit $ruff_rc, pytest exit $pytest_rc) in ${elapsed} s" >&2
if [ "$pytest_rc" != 0 ]; then exit "$pytest_rc"; fi
exit 1
