"""ExoRL's point-mass maze (its custom_dmc_tasks/point_mass_maze.py and .xml, MIT; the domain is
dm_control's point_mass, Apache 2.0): a point mass in a 0.6 x 0.6 arena split into four rooms by a
plus-shaped wall with gaps at its four ends; each episode starts in the top-left room, and the four
tasks reward being within 1.5 cm of one room's centre (`reach_top_left` ... `reach_bottom_right`).

Observations are dm_control's flat (position 2, velocity 2) = the whole physics state, actions two
motor forces in [-1, 1], 1000 steps of 0.02 s. The reward is ExoRL's: tolerance(distance, bounds
(0, 0.015), margin 0.015) x (4 + the control's tolerance) / 5.

One difference: ExoRL draws the start position with numpy's global generator, so its episodes are not
reproducible from the task's seed; here it is the task's own `random`, so `DMCEnv(name, seed)` is.
"""

from __future__ import annotations

import collections
from typing import Any

import numpy as np

DOMAIN = "point_mass_maze"
TIME_LIMIT = 20.0  # seconds: 1000 steps of 0.02 s
TARGETS = {
    "reach_top_left": (-0.15, 0.15), "reach_top_right": (0.15, 0.15),
    "reach_bottom_left": (-0.15, -0.15), "reach_bottom_right": (0.15, -0.15),
}
TARGET_SIZE = 0.015
START_X, START_Y = (-0.29, -0.15), (0.15, 0.29)  # the start's uniform ranges: the top-left room

_XML = """<mujoco model="planar point mass">
  <include file="./common/skybox.xml"/>
  <include file="./common/visual.xml"/>
  <include file="./common/materials.xml"/>
  <option timestep="0.02"/>
  <asset><material name="self2" rgba=".1 .2 .3 1"/></asset>
  <default>
    <joint type="hinge" axis="0 0 1" limited="true" range="-.29 .29" damping="1"/>
    <motor gear=".1" ctrlrange="-1 1" ctrllimited="true"/>
    <default class="wall"><geom type="box" material="site"/></default>
  </default>
  <worldbody>
    <light name="light" pos="0 0 1"/>
    <camera name="fixed" pos="0 0 .75" quat="1 0 0 0"/>
    <geom name="ground" type="plane" pos="0 0 0" size=".3 .3 .1" material="grid"/>
    <geom name="wall_x" type="plane" pos="-.3 0 .02" zaxis="1 0 0" size=".02 .3 .02" material="decoration"/>
    <geom name="wall_y" type="plane" pos="0 -.3 .02" zaxis="0 1 0" size=".3 .02 .02" material="decoration"/>
    <geom name="wall_neg_x" type="plane" pos=".3 0 .02" zaxis="-1 0 0" size=".02 .3 .02" material="decoration"/>
    <geom name="wall_neg_y" type="plane" pos="0 .3 .02" zaxis="0 -1 0" size=".3 .02 .02" material="decoration"/>
    <geom name="maze_y" class="wall" pos="0 .0 .02" zaxis="0 1 0" size=".18 .02 .02"/>
    <geom name="maze_x" class="wall" pos="0 .0 .02" zaxis="1 0 0" size=".02 .18 .02"/>
    <body name="pointmass" pos="0 0 .01">
      <camera name="cam0" pos="0 -0.3 0.3" xyaxes="1 0 0 0 0.7 0.7"/>
      <joint name="root_x" type="slide" pos="0 0 0" axis="1 0 0"/>
      <joint name="root_y" type="slide" pos="0 0 0" axis="0 1 0"/>
      <geom name="pointmass" type="sphere" size=".01" material="self" mass=".3"/>
    </body>
    <geom name="target" pos="{x} {y} .01" material="target" type="sphere" size=".015" contype="0" conaffinity="0"/>
  </worldbody>
  <tendon>
    <fixed name="t1"><joint joint="root_x" coef="1"/><joint joint="root_y" coef="0"/></fixed>
    <fixed name="t2"><joint joint="root_x" coef="0"/><joint joint="root_y" coef="1"/></fixed>
  </tendon>
  <actuator>
    <motor name="t1" tendon="t1"/>
    <motor name="t2" tendon="t2"/>
  </actuator>
</mujoco>
"""


def tasks() -> tuple[str, ...]:
    return tuple(TARGETS)


def load(task: str, seed: int | None = None, environment_kwargs: dict[str, Any] | None = None) -> Any:
    """The task as a dm_control `control.Environment` (suite.load's counterpart)."""
    from dm_control import mujoco
    from dm_control.rl import control
    from dm_control.suite import base, common
    from dm_control.suite.utils import randomizers
    from dm_control.utils import rewards

    x, y = TARGETS[task]
    target = np.array([x, y, 0.01])

    class Physics(mujoco.Physics):
        def mass_to_target_dist(self) -> float:
            return float(np.linalg.norm(target - self.named.data.geom_xpos["pointmass"]))

    class PointMassMaze(base.Task):
        def initialize_episode(self, physics: Any) -> None:
            randomizers.randomize_limited_and_rotational_joints(physics, self.random)
            physics.data.qpos[0] = self.random.uniform(*START_X)
            physics.data.qpos[1] = self.random.uniform(*START_Y)
            super().initialize_episode(physics)

        def get_observation(self, physics: Any) -> collections.OrderedDict:
            return collections.OrderedDict(position=physics.position(), velocity=physics.velocity())

        def get_reward(self, physics: Any) -> float:
            control_reward = rewards.tolerance(physics.control(), margin=1, value_at_margin=0,
                                               sigmoid="quadratic").mean()
            near = rewards.tolerance(physics.mass_to_target_dist(), bounds=(0, TARGET_SIZE), margin=TARGET_SIZE)
            return float(near * (control_reward + 4) / 5)

    physics = Physics.from_xml_string(_XML.format(x=x, y=y), common.ASSETS)
    return control.Environment(physics, PointMassMaze(random=seed), time_limit=TIME_LIMIT,
                               **(environment_kwargs or {}))
