"""Test-wide ROS 2 hygiene: localhost discovery, one DDS domain per test run, a private Context per test."""

from __future__ import annotations

import os
import random

# Must be set before rclpy is imported anywhere in the test run.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("RMW_IMPLEMENTATION", None)
# One domain per test run so two runs on one machine never cross-talk (valid ids: 0..101 on Linux).
os.environ.setdefault("FDQ_TEST_DOMAIN_ID", str(random.SystemRandom().randint(1, 101)))
os.environ["ROS_DOMAIN_ID"] = os.environ["FDQ_TEST_DOMAIN_ID"]
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402
import torch  # noqa: E402

# The networks under test are small: one intra-op thread is as fast, and it does not collapse when
# the test run shares its cores with other processes (two threads on busy cores ran ~100x slower).
torch.set_num_threads(1)


@pytest.fixture
def ros_context():
    """A fresh rclpy Context on this run's domain; pass it as `context=` to every Node and executor."""
    import rclpy

    context = rclpy.context.Context()
    rclpy.init(args=[], context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture(scope="module")
def spec():
    """The Lift task spec (policy-node and evaluation tests)."""
    from fdq_ros.spec.task_spec import load_task_spec

    return load_task_spec("lift")


@pytest.fixture(scope="module")
def policy_path(spec, tmp_path_factory):
    """A tiny exported policy for `spec`, trained once per test module."""
    from policy_helpers import train_tiny_policy

    return train_tiny_policy(spec, tmp_path_factory.mktemp("policy"))
