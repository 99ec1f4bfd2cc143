# fdq's environment for a shell: `source setup.bash` (from any directory). What a ROS 2 install's
# setup.bash gives, for a pip install of ROS 2 (no colcon install space, no `ros2` CLI): the project's
# venv (built by `make test` / `make main`, or `scripts/venv.sh true`), DDS kept on this machine, the
# one RMW the pip wheels ship, and a `ros2` command for the verb that needs nothing else:
#   ros2 run fdq_ros <executable> [args...]     e.g. ros2 run fdq_ros policy --ros-args -p policy:=...
# Where a real `ros2` is on PATH already (a full ROS 2 Jazzy install, sourced first), it is left alone.
_fdq_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
if [ ! -x "$_fdq_root/.venv/bin/python" ]; then
    echo "fdq setup.bash: $_fdq_root/.venv does not exist yet -> run 'scripts/venv.sh true' (or make test) once, then source this again" >&2
    return 2 2>/dev/null || exit 2
fi
# shellcheck disable=SC1091
source "$_fdq_root/.venv/bin/activate"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset RMW_IMPLEMENTATION

if ! type -P ros2 >/dev/null 2>&1; then
    ros2() {
        if [ "${1:-}" = "run" ] && [ "${2:-}" = "fdq_ros" ] && [ -n "${3:-}" ]; then
            local exe="$3"
            shift 3
            if ! grep -q "^    \"$exe = " "$_fdq_root/setup.py"; then
                echo "ros2 run fdq_ros: no executable '$exe' -> one of: $(sed -n 's/^    "\([^ ]*\) = .*/\1/p' "$_fdq_root/setup.py" | tr '\n' ' ')" >&2
                return 2
            fi
            "$_fdq_root/.venv/bin/$exe" "$@"
            return
        fi
        echo "ros2 ${1:-}: not available without a full ROS 2 install (this shell has ROS 2 from pip: only 'ros2 run fdq_ros <executable>') -> for topics and parameters use a ROS 2 Jazzy install; fdq's nodes and parameters: docs/data_collection.md, docs/policy_and_evaluation.md" >&2
        return 2
    }
fi
