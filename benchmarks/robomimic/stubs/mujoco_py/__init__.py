"""Stand-in: robomimic's env_robosuite imports mujoco_py at module level; the benchmark never builds
robomimic's own env (rollouts run in fdq's sim)."""


class _Unavailable(Exception):
    pass


class builder:  # noqa: N801 - the attribute robomimic reads: mujoco_py.builder.MujocoException
    MujocoException = _Unavailable
