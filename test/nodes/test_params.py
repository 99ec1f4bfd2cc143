"""One declaration per setting: a config dataclass's fields (name, type, default, comment) become the
CLI flags (fdq_core.config_cli) and the ROS parameters (fdq_ros.nodes.params) alike."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from fdq_core.cli import TRAIN_ALIASES, TRAIN_CHOICES
from fdq_core.config_cli import add_config_arguments, config_from_args, field_help
from fdq_core.training import TrainConfig
from fdq_ros.nodes.params import declare_config, reject_unknown_parameters


@dataclass
class Example:
    """A config written the way fdq's are."""

    steps: int = 10  # how many steps
    rate: float = 0.5  # a rate in [0, 1]; this comment goes on
    # onto a second line (the next field has its own comment)
    names: list[str] = field(default_factory=lambda: ["a"])  # names to use
    # The comment block above a field without one of its own
    # is its help.
    mode: str = "fast"
    verbose: bool = True  # say more
    extra: dict[str, int] = field(default_factory=dict, metadata={"help": "from metadata"})


def test_help_is_the_fields_comment():
    helps = field_help(Example)
    assert helps["steps"] == "how many steps"
    assert helps["rate"] == "a rate in [0, 1]; this comment goes on onto a second line (the next field has its own comment)"
    assert helps["mode"] == "The comment block above a field without one of its own is its help."
    assert helps["extra"] == "from metadata"


def test_flags_come_from_the_fields_with_types_and_aliases():
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, Example, skip=("extra",), aliases={"steps": ["--n"]}, choices={"mode": ["fast", "slow"]})
    cfg = config_from_args(Example, parser.parse_args(["--n", "3", "--rate", "1", "--names", "x", "y", "--no-verbose"]))
    assert cfg == Example(steps=3, rate=1.0, mode="fast", names=["x", "y"], verbose=False)
    assert isinstance(cfg.rate, float)
    with pytest.raises(SystemExit):
        parser.parse_args(["--mode", "medium"])


def test_fdq_train_keeps_its_short_flags():
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, TrainConfig, skip=("algo_params",), choices=TRAIN_CHOICES, aliases=TRAIN_ALIASES)
    args = parser.parse_args(["--steps", "7", "--threads", "2", "--fraction", "0.5", "--no-progress"])
    cfg = config_from_args(TrainConfig, args)
    assert (cfg.total_steps, cfg.num_threads, cfg.dataset_fraction, cfg.progress) == (7, 2, 0.5, False)


def test_parameters_come_from_the_same_fields(ros_context):
    node = Node("settings_test", context=ros_context,
                parameter_overrides=[Parameter("steps", value=4), Parameter("rate", value=1)])
    try:
        values = declare_config(node, Example, skip=("extra",))
        assert values == {"steps": 4, "rate": 1.0, "names": ["a"], "mode": "fast", "verbose": True}
        assert isinstance(values["rate"], float)  # `-p rate:=1` on a float setting is accepted
        helps = field_help(Example)
        for name in values:
            assert node.describe_parameter(name).description == helps[name]
        reject_unknown_parameters(node)  # every given parameter was declared
    finally:
        node.destroy_node()


def test_an_unknown_parameter_is_refused_by_name(ros_context):
    node = Node("settings_test", context=ros_context, parameter_overrides=[Parameter("stepz", value=4)])
    try:
        declare_config(node, Example, skip=("extra",))
        with pytest.raises(ValueError, match=r"unknown parameter\(s\) stepz -> use one of .*steps"):
            reject_unknown_parameters(node)
    finally:
        node.destroy_node()


def test_a_dict_field_must_be_skipped(ros_context):
    node = Node("settings_test", context=ros_context)
    try:
        with pytest.raises(TypeError, match="Example.extra"):
            declare_config(node, Example)
    finally:
        node.destroy_node()


def test_train_config_fields_all_have_help():
    helps = field_help(TrainConfig)
    assert [f.name for f in dataclasses.fields(TrainConfig) if not helps.get(f.name)] == []


def test_train_config_is_declared_as_ros_parameters_with_integer_lists(ros_context):
    """The trainer node's keep_checkpoints (an empty list by default) is an integer array, so
    `-p keep_checkpoints:=[1000,2000]` keeps those steps (a string array would match no step)."""
    node = Node("train_settings_test", context=ros_context,
                parameter_overrides=[Parameter("keep_checkpoints", value=[20, 10])])
    try:
        values = declare_config(node, TrainConfig, skip=("algo_params",))
        assert values["keep_checkpoints"] == [20, 10]
        assert TrainConfig(**values).keep_checkpoints == [10, 20]
    finally:
        node.destroy_node()


@pytest.mark.parametrize("given,bcq,td3_bc", [(None, False, True), (True, True, True), (False, False, False)])
def test_state_normalisation_not_given_is_the_algorithms_own(ros_context, given, bcq, td3_bc):
    """normalize_states left out (flag or parameter) takes the algorithm's own: raw states for bcq
    (as robomimic's, measured better on Lift-MG), standardised for the others; given, it wins."""
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, TrainConfig, skip=("algo_params",))
    flag = [] if given is None else ["--normalize-states" if given else "--no-normalize-states"]
    overrides = [] if given is None else [Parameter("normalize_states", value=given)]
    for algo, want in (("bcq", bcq), ("td3_bc", td3_bc)):
        assert config_from_args(TrainConfig, parser.parse_args(["--algo", algo, *flag])).normalize_states is want
        node = Node("normalize_states_test", context=ros_context, parameter_overrides=overrides)
        try:
            values = declare_config(node, TrainConfig, skip=("algo_params",))
        finally:
            node.destroy_node()
        assert TrainConfig(**{**values, "algo": algo}).normalize_states is want


def test_a_yes_no_parameter_that_is_not_true_or_false_is_refused(ros_context):
    node = Node("normalize_states_bad", context=ros_context,
                parameter_overrides=[Parameter("normalize_states", value="maybe")])
    try:
        with pytest.raises(ValueError, match="normalize_states must be true or false"):
            declare_config(node, TrainConfig, skip=("algo_params",))
    finally:
        node.destroy_node()
