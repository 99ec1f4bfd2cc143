#!/usr/bin/env bash
# Creates (or reuses) .venv from the pinned requirements, then runs the given command inside it.
# A venv is rebuilt whenever its requirements change, so a stale one is never used.
#   scripts/venv.sh [--with-d3rlpy] [--with-robomimic] [--with-minari] [--with-lerobot] COMMAND...
# --with-d3rlpy also sets up .venv-d3rlpy (benchmarks/requirements-bench.txt: the training benchmark's
# anchor, which pins other numpy/gym versions than fdq) and points FDQ_D3RLPY_PYTHON at it, unless
# that is set already. --with-robomimic likewise sets up .venv-robomimic (robomimic 0.3.0 for the
# side-by-side benchmark, benchmarks/robomimic/) and FDQ_ROBOMIMIC_PYTHON. --with-minari sets up
# .venv-minari (test/requirements-minari.txt: Minari's own package, which needs numpy 2, for the test
# that checks fdq's Minari files against it) and FDQ_MINARI_PYTHON. --with-lerobot sets up .venv-lerobot
# (test/requirements-lerobot.txt, then lerobot 0.4.4 without its pins, for the test that checks fdq's
# LeRobot files against it) and FDQ_LEROBOT_PYTHON.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"

# ensure_venv DIR HASH INSTALL...: (re)build DIR unless its stamp matches HASH, then run INSTALL in it.
ensure_venv() {
    local venv="$1" want="$2"
    shift 2
    local stamp="$venv/.fdq-requirements.sha256"
    if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
        echo "[fdq] setting up $venv from pinned requirements (first run takes a few minutes)" >&2
        rm -rf "$venv"
        "$python" -m venv "$venv"
        "$venv/bin/python" -m pip install --quiet --upgrade pip
        "$@"
        echo "$want" > "$stamp"
    fi
}

with_d3rlpy=0
with_robomimic=0
with_minari=0
with_lerobot=0
while true; do
    case "${1:-}" in
        --with-d3rlpy) with_d3rlpy=1 ;;
        --with-robomimic) with_robomimic=1 ;;
        --with-minari) with_minari=1 ;;
        --with-lerobot) with_lerobot=1 ;;
        *) break ;;
    esac
    shift
done

venv="${FDQ_VENV:-$root/.venv}"
ensure_venv "$venv" "$(cat "$root"/requirements*.txt "$root/setup.py" | sha256sum | cut -d' ' -f1)" \
    sh -c '"$1/bin/python" -m pip install --quiet -r "$2/requirements-dev.txt" &&
           "$1/bin/python" -m pip install --quiet --no-deps -e "$2"' _ "$venv" "$root"

if [ "$with_d3rlpy" = 1 ] && [ -z "${FDQ_D3RLPY_PYTHON:-}" ]; then
    bench_venv="$root/.venv-d3rlpy"
    ensure_venv "$bench_venv" "$(sha256sum "$root/benchmarks/requirements-bench.txt" | cut -d' ' -f1)" \
        "$bench_venv/bin/python" -m pip install --quiet -r "$root/benchmarks/requirements-bench.txt"
    export FDQ_D3RLPY_PYTHON="$bench_venv/bin/python"
fi

if [ "$with_robomimic" = 1 ] && [ -z "${FDQ_ROBOMIMIC_PYTHON:-}" ]; then
    rm_venv="$root/.venv-robomimic"
    rm_reqs="$root/benchmarks/robomimic/requirements-robomimic.txt"
    # robomimic itself without its install_requires (torchvision, egl_probe: unused by low-dim runs).
    ensure_venv "$rm_venv" "$(sha256sum "$rm_reqs" | cut -d' ' -f1)" \
        sh -c '"$1/bin/python" -m pip install --quiet -r "$2" &&
               "$1/bin/python" -m pip install --quiet --no-deps robomimic==0.3.0' _ "$rm_venv" "$rm_reqs"
    export FDQ_ROBOMIMIC_PYTHON="$rm_venv/bin/python"
fi

if [ "$with_minari" = 1 ] && [ -z "${FDQ_MINARI_PYTHON:-}" ]; then
    mn_venv="$root/.venv-minari"
    mn_reqs="$root/test/requirements-minari.txt"
    ensure_venv "$mn_venv" "$(sha256sum "$mn_reqs" | cut -d' ' -f1)" \
        "$mn_venv/bin/python" -m pip install --quiet -r "$mn_reqs"
    export FDQ_MINARI_PYTHON="$mn_venv/bin/python"
fi

if [ "$with_lerobot" = 1 ] && [ -z "${FDQ_LEROBOT_PYTHON:-}" ]; then
    lr_venv="$root/.venv-lerobot"
    lr_reqs="$root/test/requirements-lerobot.txt"
    lr_pin="lerobot==0.4.4"  # without its install_requires (see the requirements file)
    ensure_venv "$lr_venv" "$( (echo "$lr_pin"; cat "$lr_reqs") | sha256sum | cut -d' ' -f1)" \
        sh -c '"$1/bin/python" -m pip install --quiet -r "$2" &&
               "$1/bin/python" -m pip install --quiet --no-deps "$3"' _ "$lr_venv" "$lr_reqs" "$lr_pin"
    export FDQ_LEROBOT_PYTHON="$lr_venv/bin/python"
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
