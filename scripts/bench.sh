#!/usr/bin/env bash
# Run the benchmarks and regenerate bench/REPORT.md and bench/figures/*.png:
#   bash scripts/bench.sh [--quick] [--only accuracy|speed|dds] [--out DIR] [--jobs N]
#
# Bootstraps .venv on first use (see scripts/env.sh), which also confines DDS to
# this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and sets ROS_DOMAIN_ID.
set -euo pipefail

# shellcheck source=scripts/env.sh
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$REPO_ROOT"

export MPLBACKEND=Agg
exec "$PYTHON" -m bench.run "$@"
