#!/usr/bin/env bash
# Run the test suite: bash scripts/test.sh [pytest args...]
#
# Bootstraps .venv on first use (see scripts/env.sh). Soak tests are excluded
# unless a marker expression is given with -m. "No tests collected" (pytest
# exit code 5) is reported as a failure.
set -euo pipefail

# shellcheck source=scripts/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$REPO_ROOT"

marker_args=(-m 'not soak')
for arg in "$@"; do
    case "$arg" in
        -m | -m?*) marker_args=() ;;
    esac
done

rc=0
"$PYTHON" -m pytest test -q -p no:cacheprovider "${marker_args[@]}" "$@" || rc=$?
if [ "$rc" -eq 5 ]; then
    echo 'scripts/test.sh: no tests were collected' >&2
    rc=1
fi
exit "$rc"
