#!/usr/bin/env bash
# Creates (or reuses) .venv from the pinned requirements, then runs the given command inside it.
# The venv is rebuilt whenever requirements*.txt change, so a stale one is never used.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${FDQ_VENV:-$root/.venv}"
python="${PYTHON:-python3}"
stamp="$venv/.fdq-requirements.sha256"
want="$(cat "$root"/requirements*.txt "$root/setup.py" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[fdq] setting up $venv from pinned requirements (first run takes a few minutes)" >&2
    rm -rf "$venv"
    "$python" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    "$venv/bin/python" -m pip install --quiet -r "$root/requirements-dev.txt"
    "$venv/bin/python" -m pip install --quiet --no-deps -e "$root"
    echo "$want" > "$stamp"
fi
# ROS 2 hygiene: discovery on this host only, the only RMW the pip wheels ship, and the venv as the
# ament prefix so the package index resolves.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset RMW_IMPLEMENTATION
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export PATH="$venv/bin:$PATH"
export VIRTUAL_ENV="$venv"
cd "$root"
exec "$@"
