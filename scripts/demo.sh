#!/usr/bin/env bash
# Run the simulated-cell demo: bash scripts/demo.sh [demo args...]
#
# Bootstraps .venv on first use (see scripts/env.sh).
set -euo pipefail

# shellcheck source=scripts/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$REPO_ROOT"

exec "$PYTHON" -m collision_detector.sim.demo "$@"
