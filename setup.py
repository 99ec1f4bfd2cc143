"""ament_python package: `colcon build` installs the nodes to lib/fdq_ros, `pip install -e .` puts them on PATH."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "fdq_ros"

# Console scripts. The short names are what `ros2 run fdq_ros <name>` runs; the fdq-* names are the
# plain CLIs that need no ROS install.
CONSOLE_SCRIPTS = [
    "fdq-train = fdq_core.cli:train_main",
    "fdq-rank = fdq_core.cli:rank_main",
    "fdq-pendulum-data = fdq_core.envs.pendulum:dataset_main",
    "bag_to_dataset = fdq_ros.converter:main",
    "fdq-convert = fdq_ros.converter:main",
    "sim_arm = fdq_ros.sim_arm:main",
    "behavior = fdq_ros.behavior:main",
    "recorder = fdq_ros.recorder:main",
    "fdq-collect = fdq_ros.collect:main",
    "policy = fdq_ros.policy_node:main",
    "evaluate = fdq_ros.evaluate:main",
    "fdq-evaluate = fdq_ros.evaluate:main",
    "trainer = fdq_ros.trainer_node:main",
    "fdq-study = fdq_ros.study:main",
    "fdq-main = fdq_ros.main_job:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["fdq_core", "fdq_core.*", "fdq_ros", "fdq_ros.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="fdq developers",
    maintainer_email="dev@fdq.invalid",
    description="Offline RL from logged ROS 2 topics with forward-dynamics pretraining of the Q-network.",
    license="Apache-2.0",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
