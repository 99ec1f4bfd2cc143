"""Commands at another rate than the control step (`command.aggregate`): a 100 Hz command stream
into a 20 Hz dataset. Bags from test/robot_bags.py send each tick's action as 5 sub-commands whose
mean (absolute commands) or sum (delta commands) is exactly the ground truth's action; the converted
actions are compared with that truth value by value, not only counted."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import robot_bags as rb
import yaml
from real_cell import CELL_SPEC, expected_observations

from fdq_ros.convert.align import AlignConfig, Step, StepAligner
from fdq_ros.convert.converter import convert_bags
from fdq_ros.spec.task_spec import TaskSpecError, parse_task_spec


def spec(aggregate: str | None = None, step_source: str = "grid", **command):
    data = yaml.safe_load(CELL_SPEC)  # the real cell of test_real_logs, its commands at 100 Hz
    data["name"] = "teleop_lift"
    data["alignment"]["step_source"] = step_source
    if aggregate is not None:
        data["command"]["aggregate"] = aggregate
    data["command"].update(command)
    return parse_task_spec(data, "teleop_lift (test)")


def convert(gt: rb.GroundTruth, task, out):
    report = convert_bags(gt.bags, task, out)
    with h5py.File(out) as f:
        return report, {k: f[k][()] for k in f}


def located(gt: rb.GroundTruth, data: dict) -> list[tuple[rb.EpisodeTruth, int]]:
    """(episode, tick) of every converted transition: its stamp must be one of the truth's ticks."""
    by_tick = {int(t): (ep, k) for ep in gt.episodes for k, t in enumerate(ep.ticks_ns.tolist())}
    return [by_tick[int(s)] for s in data["stamps_ns"].tolist()]


TELEOP = ("delta",) * 6 + ("absolute",)  # a teleop device: arm deltas, an absolute gripper button


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """The same cell, its 20 Hz actions sent at 100 Hz: absolute commands (mean), deltas (sum), and
    both (arm deltas, absolute gripper)."""
    d = tmp_path_factory.mktemp("teleop")
    return {kind: rb.write_robot_bag(d / (kind if isinstance(kind, str) else "teleop"), episodes=12, seed=3, sensor_lead_s=0.2, command_rate_hz=100,
                                     command_kind=kind)
            for kind in ("absolute", "delta", TELEOP)}


# -- the bags ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["absolute", "delta", TELEOP])
def test_the_bag_sends_five_sub_commands_per_tick_that_aggregate_to_the_action_exactly(bags, kind):
    gt = bags[kind]
    msgs = gt.messages("/cmd")
    assert len(msgs) == 5 * sum(ep.steps for ep in gt.episodes)
    for ep in gt.episodes:
        mine = sorted((m for m in ep.messages["/cmd"]), key=lambda m: m.stamp_ns)
        stamps = np.array([m.stamp_ns for m in mine]).reshape(ep.steps, 5)
        np.testing.assert_array_equal(stamps, ep.ticks_ns[: ep.steps, None] + 10_000_000 * np.arange(5))
        sub = np.array([m.values for m in mine]).reshape(ep.steps, 5, 7)
        np.testing.assert_array_equal(sub, ep.commands)
        total = sub[:, 0]
        for j in range(1, 5):  # in stamp order, as the converter sums
            total = total + sub[:, j]
        kinds = [kind] * 7 if isinstance(kind, str) else kind
        aggregate = np.where(np.array(kinds) == "absolute", total / 5, total)
        np.testing.assert_array_equal(aggregate, ep.actions)  # exactly, not within rounding
        np.testing.assert_array_equal(ep.actions.astype(np.float32), ep.actions)  # float32 holds it
        assert not np.array_equal(sub[:, 0], ep.actions)  # the first sub-command is not the action
        assert np.abs(sub[:, :, np.array(kinds) == "absolute"]).max(initial=0.0) <= 1.0


def test_a_20_hz_command_rate_writes_the_default_bytes_and_bad_rates_are_refused(tmp_path):
    a = rb.write_robot_bag(tmp_path / "a", episodes=2, seed=4)
    b = rb.write_robot_bag(tmp_path / "b", episodes=2, seed=4, command_rate_hz=20.0)
    assert a.bags[0].read_bytes() == b.bags[0].read_bytes() and b.episodes[0].commands is None
    with pytest.raises(ValueError, match="multiple of 20"):
        rb.write_robot_bag(tmp_path / "c", episodes=1, command_rate_hz=30.0)
    with pytest.raises(ValueError, match="command_kind"):
        rb.write_robot_bag(tmp_path / "d", episodes=1, command_rate_hz=100.0, command_kind="velocity")


# -- conversion ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "aggregate"), [("absolute", "mean"), ("delta", "sum"),
                                                 (TELEOP, ["sum"] * 6 + ["mean"]),
                                                 ("absolute", "latest"), ("delta", "latest")])
def test_converted_actions_equal_the_truths_aggregated_actions(bags, tmp_path, kind, aggregate):
    gt = bags[kind]
    report, data = convert(gt, spec(aggregate), tmp_path / "out.hdf5")
    steps = sum(ep.steps for ep in gt.episodes)
    assert report.kept >= 0.95 * steps, report.format()
    where = located(gt, data)
    assert len(where) == report.kept
    for i, (ep, k) in enumerate(where):
        # mean / sum: the action of the step; latest: the command in force at the step, the first
        # sub-command (stamped at the tick), not the action
        want = ep.actions[k] if aggregate != "latest" else ep.commands[k, 0]
        np.testing.assert_array_equal(data["actions"][i], want.astype(np.float32))
        np.testing.assert_array_equal(data["observations"][i], expected_observations(ep)[k])
    assert report.clipped_actions == 0
    assert int(data["terminals"].sum()) == sum(gt.successes) == report.successes
    assert report.steps == steps  # the grid makes no steps in the resets between episodes


def test_one_sqlite3_bag_per_episode_sums_the_same(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "eps", episodes=4, seed=11, layout="per_episode", storage="sqlite3",
                            sensor_lead_s=0.2, command_rate_hz=100, command_kind="delta")
    report, data = convert(gt, spec("sum"), tmp_path / "out.hdf5")
    assert report.kept == sum(ep.steps for ep in gt.episodes), report.format()
    want = np.array([ep.actions[k] for ep, k in located(gt, data)], dtype=np.float32)
    np.testing.assert_array_equal(data["actions"], want)


def test_the_grid_restarts_in_each_episodes_phase(tmp_path):
    # resets of 3.025 s: every episode's ticks sit half a period off the previous episode's grid
    gt = rb.write_robot_bag(tmp_path / "phase", episodes=6, seed=5, sensor_lead_s=0.2, command_rate_hz=100,
                            reset_s=3.025)
    report, data = convert(gt, spec("mean"), tmp_path / "out.hdf5")
    assert report.kept == sum(ep.steps for ep in gt.episodes), report.format()
    for i, (ep, k) in enumerate(located(gt, data)):  # every stamp is a tick of its own episode
        np.testing.assert_array_equal(data["actions"][i], ep.actions[k].astype(np.float32))


def test_a_sum_beyond_the_bounds_is_clipped_to_them_and_counted(bags, tmp_path):
    gt = bags["absolute"]  # absolute commands summed: five times the action, often beyond [-1, 1]
    report, data = convert(gt, spec("sum"), tmp_path / "out.hdf5")
    where = located(gt, data)
    sums = np.array([ep.commands[k].sum(axis=0) for ep, k in where])
    np.testing.assert_array_equal(data["actions"], np.clip(sums, -1.0, 1.0).astype(np.float32))
    assert report.clipped_actions == int((np.abs(sums) > 1.0).any(axis=1).sum()) > 0
    assert "actions clipped to the spec's bounds" in report.format()


def test_a_fast_stream_stepped_per_command_is_named_in_a_warning(bags, tmp_path):
    report, _data = convert(bags["absolute"], spec(step_source="command"), tmp_path / "out.hdf5")
    (warning,) = report.bags[0].warnings
    assert "/cmd:" in warning and "faster than control_rate_hz" in warning and "step_source: grid" in warning


# -- the aligner: empty and late windows -----------------------------------------------------------------

PERIOD = 50_000_000


def _aligner(aggregate: str) -> StepAligner:
    return StepAligner(AlignConfig(topics=["/obs"], scalar_names=["x"], obs_order=None, period_ns=PERIOD,
                                   tolerance_ns=25_000_000, step_source="grid", reward_topic=False,
                                   episode_held=True, command_aggregate=aggregate))


def _feed(aligner: StepAligner, skip_tick: int | None = None, late: bool = False) -> list[Step]:
    """10 ticks: an observation at each, 5 sub-commands of value 10 k + j per tick (none at `skip_tick`)."""
    base = 10**12
    aligner.add_episode(base - 1, base - 1, 0.0)
    for k in range(10):
        t = base + k * PERIOD
        aligner.add_feature(0, t, t, (float(k),))
        aligner.add_success(t, t, 0.0)
        for j in range(5):
            if k != skip_tick:
                aligner.add_command(t + j * 10_000_000, t + j * 10_000_000, (10.0 * k + j,))
        aligner.advance(t + 45_000_000)
        if late and k == 6:  # a sub-command of tick 2, logged long after that step resolved
            aligner.add_command(base + 2 * PERIOD + 5_000_000, t + 46_000_000, (999.0,))
    aligner.finish()
    return [e for e in aligner.events if isinstance(e, Step)]


@pytest.mark.parametrize(("aggregate", "value"), [("mean", lambda k: 10.0 * k + 2.0),
                                                  ("sum", lambda k: 50.0 * k + 10.0),
                                                  ("latest", lambda k: 10.0 * k)])
def test_an_empty_window_drops_its_step_as_missing_command(aggregate, value):
    # (latest holds the command in force instead, while it is no older than the command's max_age)
    steps = _feed(_aligner(aggregate), skip_tick=4)
    assert [s.t - steps[0].t for s in steps] == [k * PERIOD for k in range(10)]  # a hole, not a pause
    for k, s in enumerate(steps):
        if k == 4 and aggregate == "latest":  # the last sub-command of tick 3 is 10 ms old: in force
            assert s.action == (34.0,) and s.action_problem is None
        elif k == 4:
            assert s.action is None and s.action_problem == "missing:command"
        else:
            assert s.action == (value(k),) and s.action_problem is None


def test_a_command_for_a_resolved_window_is_counted_late_and_changes_no_step():
    aligner = _aligner("mean")
    steps = _feed(aligner, late=True)
    assert aligner.late_commands == 1
    assert [s.action for s in steps] == [(10.0 * k + 2.0,) for k in range(10)]


# -- the task spec ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(("change", "message"), [
    (dict(aggregate="mean", step_source="command"),
     "command.aggregate: mean needs alignment.step_source: grid"),
    (dict(aggregate="sum", step_source="command"), "set alignment.step_source: grid, or command.aggregate: latest"),
    (dict(aggregate="median"), "command.aggregate: is 'median' -> use one of ('latest', 'mean', 'sum')"),
    (dict(aggregate=None, agregate="mean"), "command: unknown key(s) ['agregate']"),
    (dict(aggregate=["sum"] * 6), "command.aggregate: has 6 entries but the command has 7 fields"),
    (dict(aggregate=["sum"] * 6 + ["latest"]), "mixes latest with mean / sum"),
    (dict(aggregate=["sum"] * 6 + ["mean"], step_source="command"), "mean / sum needs alignment.step_source: grid"),
])
def test_bad_aggregations_are_refused_in_one_line(change, message):
    with pytest.raises(TaskSpecError) as err:
        spec(**change)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("task spec teleop_lift (test): command")


def test_the_aggregate_is_part_of_the_contract():
    prints = {a: spec(a).fingerprint() for a in ("latest", "mean", "sum")}
    prints["per axis"] = spec(["sum"] * 6 + ["mean"]).fingerprint()
    assert len(set(prints.values())) == 4
    assert spec(None).fingerprint() == prints["latest"]  # specs without the key keep their fingerprint
    assert spec(None).command.aggregate == "latest" and spec("sum").command.aggregate == "sum"
    assert spec(["mean"] * 7) == spec("mean")  # one mode for every axis is that mode
    assert spec(["sum"] * 6 + ["mean"]).command.aggregate == ("sum",) * 6 + ("mean",)
