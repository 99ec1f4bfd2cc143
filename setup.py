"""ament_python package: `colcon build` installs the nodes to lib/fdq_ros, `pip install -e .` puts them on PATH."""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "fdq_ros"

# Console scripts. The short names are what `ros2 run fdq_ros <name>` runs; the fdq-* names are the
# plain CLIs that need no ROS install.
CONSOLE_SCRIPTS = [
    "fdq-train = fdq_core.cli:train_main",
    "fdq-train-online = fdq_core.cli:train_online_main",
    "fdq-online-study = fdq_experiments.online_study:main",
    "fdq-export = fdq_core.cli:export_main",
    "fdq-rank = fdq_core.cli:rank_main",
    "fdq-pendulum-data = fdq_core.envs.pendulum:dataset_main",
    "fdq-d4rl-data = fdq_experiments.d4rl_recipe:main",
    "fdq-minari = fdq_core.data.minari:save_main",
    "fdq-lerobot = fdq_core.data.lerobot:main",
    "bag_to_dataset = fdq_ros.tools.bag_to_dataset:main",
    "fdq-convert = fdq_ros.convert.converter:main",
    "fdq-inspect = fdq_ros.convert.inspect:main",
    "sim_arm = fdq_ros.nodes.sim_arm:main",
    "behavior = fdq_ros.nodes.behavior:main",
    "recorder = fdq_ros.nodes.recorder:main",
    "fdq-collect = fdq_ros.tools.collect:main",
    "policy = fdq_ros.nodes.policy:main",
    "evaluate = fdq_ros.tools.evaluate:main",
    "fdq-evaluate = fdq_ros.tools.evaluate:main",
    "trainer = fdq_ros.nodes.trainer:main",
    "fdq-study = fdq_experiments.study:main",
    "fdq-monitor-study = fdq_experiments.monitor_study:main",
    "fdq-main = fdq_experiments.main_job:main",
    "fdq-cell = fdq_experiments.cell_job:main",
    "bringup = fdq_ros.nodes.bringup:main",
]

# `pip install -e .[ray]`: fdq-study's Ray backend, pinned in requirements-ray.txt.
RAY = [line.strip() for line in (Path(__file__).parent / "requirements-ray.txt").read_text().splitlines()
       if line.strip() and not line.startswith("#")]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["fdq_core", "fdq_core.*", "fdq_ros", "fdq_ros.*", "fdq_experiments"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    extras_require={"ray": RAY},
    zip_safe=True,
    maintainer="fdq developers",
    maintainer_email="dev@fdq.invalid",
    description="Offline RL from logged ROS 2 topics with forward-dynamics pretraining of the Q-network.",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
