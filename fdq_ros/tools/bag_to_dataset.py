"""`ros2 run fdq_ros bag_to_dataset`: the converter with its settings as ROS parameters.

    ros2 run fdq_ros bag_to_dataset --ros-args -p bags:="[bags/lift_mg_a, bags/lift_mg_b]" -p spec:=lift \
        -p out:=data/lift.hdf5

The parameters are `fdq_ros.convert.converter.ConvertConfig`'s fields (fdq-convert's flags under their
field names), declared from it; plain flags (`bag_to_dataset BAG... --spec lift --out x.hdf5`) work too.
Here rather than in convert/ because reading ROS parameters needs rclpy, which convert/ never imports.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from fdq_core.errors import run_tool
from fdq_ros.convert.converter import ConvertConfig, convert_main
from fdq_ros.convert.converter import main as convert_cli
from fdq_ros.nodes.params import config_from_ros_args

PROG = "bag_to_dataset"
EPILOG = ("As ROS parameters, the same settings under their field names: bag_to_dataset --ros-args "
          "-p bags:=\"[bags/lift_mg_a, bags/lift_mg_b]\" -p spec:=lift -p out:=data/lift.hdf5 (or --params-file FILE)")


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" not in args:
        return convert_cli(args, prog=PROG, epilog=EPILOG)

    def body() -> int:
        config = config_from_ros_args(ConvertConfig, PROG, args)
        if config.missing():
            names = {"BAG": "bags", "--spec": "spec", "--out": "out"}
            raise ValueError(f"set the parameters {', '.join(names[m] for m in config.missing())} "
                             f"(-p bags:=\"[a, b]\" -p spec:=lift -p out:=data.hdf5, or a --params-file)")
        return convert_main(config, prog=PROG)

    return run_tool(PROG, body, expected=(ValueError,))


if __name__ == "__main__":
    sys.exit(main())
