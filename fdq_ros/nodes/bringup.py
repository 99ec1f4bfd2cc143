"""Several fdq nodes in one process, each configured from one parameters file: the launch-free way to
start the sim arm, the policy node and the recorder (and the behaviour node) together. Why: launch is
not on pip; one process on one executor is also what the tests and tools run.

    python -m fdq_ros.nodes.bringup sim_arm policy recorder --ros-args --params-file config/bringup.yaml
    ros2 run fdq_ros bringup sim_arm policy recorder --ros-args --params-file config/bringup.yaml

Each node reads its own section of the file (top-level keys are node names; `/**` holds what they all
share, e.g. `task`), as a launch file would hand it. Ctrl-C or SIGTERM stops all of them (the recorder
closes its bag); with `sim_arm`'s max_episodes they end once those are done. A node that cannot start
is one line naming it, exit 2.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from fdq_ros.nodes.runtime import NodeEntry, run_nodes


def _entries() -> dict[str, NodeEntry]:
    """The nodes by name: (name, constructor, what to say at the end, when it is done)."""
    from fdq_ros.nodes.behavior import BehaviorNode
    from fdq_ros.nodes.policy import PolicyNode
    from fdq_ros.nodes.recorder import RecorderNode, say_written
    from fdq_ros.nodes.sim_arm import SimArmNode, episodes_done, say_episodes

    return {"sim_arm": ("sim_arm", SimArmNode, say_episodes, episodes_done),
            "policy": ("policy", PolicyNode, None, None),
            "recorder": ("recorder", RecorderNode, say_written, None),
            "behavior": ("behavior", BehaviorNode, None, None)}


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    split = args.index("--ros-args") if "--ros-args" in args else len(args)
    names, ros_args = args[:split], args[split:]
    entries = _entries()
    unknown = [n for n in names if n not in entries]
    if not names or unknown or len(set(names)) != len(names):
        what = f"unknown node(s) {unknown}" if unknown else "each node once" if names else "no node named"
        print(f"bringup: {what}: give some of {', '.join(entries)} (each once), then --ros-args --params-file FILE",
              file=sys.stderr)
        sys.exit(2)
    run_nodes([entries[n] for n in names], "bringup", ["bringup", *ros_args])


if __name__ == "__main__":
    main()
