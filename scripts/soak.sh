#!/usr/bin/env bash
# Soak test: the simulated cell at 1 kHz and the detector node for SOAK_SECONDS
# (default 600 s): detector memory, dropped messages, false collision events.
#
#   scripts/soak.sh                    # 10 minutes
#   SOAK_SECONDS=120 scripts/soak.sh   # a 2-minute check
#
# Extra arguments go to pytest. Prints the figures; exits non-zero when memory grows,
# messages drop or a false event occurs (see test/test_soak.py).
set -euo pipefail

# shellcheck source=scripts/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$REPO_ROOT"

export SOAK_SECONDS="${SOAK_SECONDS:-600}"
exec "$PYTHON" -m pytest test/test_soak.py -m soak -s -p no:cacheprovider "$@"
