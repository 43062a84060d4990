# shellcheck shell=bash
# Environment for collision_detector scripts. Source it, do not execute it:
#
#   source scripts/env.sh
#
# Safe under `set -euo pipefail`. After sourcing:
#   REPO_ROOT   absolute path of the repository
#   VENV_DIR    $REPO_ROOT/.venv (override with COLLISION_DETECTOR_VENV)
#   PYTHON      the venv's python
# and the venv is on PATH, the repository is on PYTHONPATH, and DDS traffic is
# confined to this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
#
# With /opt/ros/jazzy present, it is sourced and .venv is created with
# --system-site-packages; only missing Python packages are pip-installed.
# Without it, .venv gets the pinned ROS 2 Jazzy wheels and all tools listed in
# scripts/requirements.txt. Re-runs skip pip while the requirement list is
# unchanged (stamp file .venv/.collision_detector-deps).

cd_log() { printf '[collision_detector] %s\n' "$*" >&2; }

# Source a file that may reference unset variables (ROS setup files do),
# even when the caller runs with `set -u`.
cd_source_nounset_safe() {
    local had_u=0
    case $- in *u*) had_u=1 ;; esac
    set +u
    # shellcheck disable=SC1090
    source "$1"
    local rc=$?
    if [ "$had_u" = 1 ]; then set -u; fi
    return "$rc"
}

cd_sha256() {
    if command -v sha256sum >/dev/null 2>&1; then
        sha256sum | cut -d' ' -f1
    elif command -v shasum >/dev/null 2>&1; then
        shasum -a 256 | cut -d' ' -f1
    else
        cksum | cut -d' ' -f1
    fi
}

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export REPO_ROOT

# --- DDS isolation (mandatory for every process that touches DDS) -----------
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"

ROS_DISTRO_SETUP="${COLLISION_DETECTOR_ROS_SETUP:-/opt/ros/jazzy/setup.bash}"
VENV_DIR="${COLLISION_DETECTOR_VENV:-$REPO_ROOT/.venv}"
REQUIREMENTS="$REPO_ROOT/scripts/requirements.txt"
export VENV_DIR

if [ -f "$ROS_DISTRO_SETUP" ]; then
    CD_MODE=system-ros
    cd_source_nounset_safe "$ROS_DISTRO_SETUP" || { cd_log "ERROR: sourcing $ROS_DISTRO_SETUP failed"; return 1; }
    # keep the isolation even if setup.bash changed it
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
    export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
else
    CD_MODE=wheels
    # only Fast DDS is installed from the wheels
    if [ -n "${RMW_IMPLEMENTATION:-}" ] && [ "$RMW_IMPLEMENTATION" != rmw_fastrtps_cpp ]; then
        cd_log "RMW_IMPLEMENTATION=$RMW_IMPLEMENTATION is not installed; using rmw_fastrtps_cpp"
    fi
    export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
fi

cd_bootstrap_venv() {
    local base_python="${COLLISION_DETECTOR_PYTHON:-python3}"
    local want_system=false
    [ "$CD_MODE" = system-ros ] && want_system=true

    # Recreate a venv that is broken or was made for the other mode.
    if [ -e "$VENV_DIR" ]; then
        local have_system=false
        if grep -qiE '^include-system-site-packages *= *true' "$VENV_DIR/pyvenv.cfg" 2>/dev/null; then
            have_system=true
        fi
        if ! "$VENV_DIR/bin/python" -c 'import sys' >/dev/null 2>&1 \
                || [ "$have_system" != "$want_system" ]; then
            cd_log "recreating $VENV_DIR"
            rm -rf "$VENV_DIR"
        fi
    fi
    if [ ! -e "$VENV_DIR" ]; then
        cd_log "creating $VENV_DIR ($CD_MODE)"
        if [ "$want_system" = true ]; then
            "$base_python" -m venv --system-site-packages "$VENV_DIR" || { cd_log "ERROR: venv creation failed"; return 1; }
        else
            "$base_python" -m venv "$VENV_DIR" || { cd_log "ERROR: venv creation failed"; return 1; }
        fi
    fi

    local py="$VENV_DIR/bin/python"
    local stamp="$VENV_DIR/.collision_detector-deps"
    local digest
    digest="$({ echo "$CD_MODE"; "$py" -c 'import sys; print(sys.version)'; cat "$REQUIREMENTS"; } | cd_sha256)"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$digest" ]; then
        return 0
    fi

    local -a pip=("$py" -m pip install -q --disable-pip-version-check)
    if [ "$CD_MODE" = wheels ]; then
        cd_log "installing pinned ROS 2 Jazzy wheels and tools (scripts/requirements.txt)"
        "${pip[@]}" -r "$REQUIREMENTS" || { cd_log "ERROR: pip install failed"; return 1; }
    else
        # Install only the requirements whose module cannot be imported.
        local missing
        missing="$("$py" - "$REQUIREMENTS" <<'PYEOF'
import importlib
import importlib.metadata
import re
import sys

for line in open(sys.argv[1], encoding='utf-8'):
    m = re.match(r'^\s*([^#\s][^#]*?)\s*#\s*import:\s*(\S+)(.*)', line)
    if not m:
        continue
    spec, module, rest = m.groups()
    try:
        if module.startswith('dist:'):
            importlib.metadata.distribution(module[len('dist:'):])
        else:
            importlib.import_module(module)
    except Exception as exc:
        if 'wheels only' in rest:
            print('[collision_detector] WARNING: cannot import %s from the ROS install (%s);'
                  ' run rosdep install for this package' % (module, exc), file=sys.stderr)
        else:
            print(spec)
PYEOF
)" || { cd_log "ERROR: dependency check failed"; return 1; }
        if [ -n "$missing" ]; then
            cd_log "installing missing: $(echo "$missing" | tr '\n' ' ')"
            # shellcheck disable=SC2086
            "${pip[@]}" $missing || { cd_log "ERROR: pip install failed"; return 1; }
        fi
    fi
    echo "$digest" >"$stamp"
}

if command -v flock >/dev/null 2>&1; then
    mkdir -p "$(dirname "$VENV_DIR")"
    exec {cd_lock_fd}>"$VENV_DIR.lock"
    flock "$cd_lock_fd"
    cd_bootstrap_venv || { flock -u "$cd_lock_fd"; exec {cd_lock_fd}>&-; return 1 2>/dev/null || exit 1; }
    flock -u "$cd_lock_fd"
    exec {cd_lock_fd}>&-
else
    cd_bootstrap_venv || { return 1 2>/dev/null || exit 1; }
fi

export VIRTUAL_ENV="$VENV_DIR"
export PATH="$VENV_DIR/bin:$PATH"
PYTHON="$VENV_DIR/bin/python"
export PYTHON

# The package is importable from the repository root without building.
export PYTHONPATH="$REPO_ROOT${PYTHONPATH:+:$PYTHONPATH}"
