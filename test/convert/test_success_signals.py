"""Success signals as real task managers publish them: once, on success, never unset; an enumerated
task state (0 running, 1 succeeded, 2 failed) that holds its verdict through the reset; a
std_msgs/Empty event; a topic that a failed episode's bag does not have at all. Each bag here is the
tiny lock-step recording (bag_builder) whose success comes from such a topic instead of /task_state."""

from __future__ import annotations

from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest
import yaml

from fdq_ros.convert.converter import BagConversionError, convert_bags
from fdq_ros.convert.inspect import inspect_bags
from fdq_ros.spec.task_spec import TaskSpecError, parse_task_spec

EPISODES = 3
STATES = 6  # per episode: commands 0..4, state 5 the one after the last command
BOOL, UINT8, EMPTY = "std_msgs/msg/Bool", "std_msgs/msg/UInt8", "std_msgs/msg/Empty"


def _spec(tmp_path: Path, success: str) -> Path:
    text = bb.TINY_SPEC.replace(
        'success: {topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[1]", name: success}',
        f"success: {success}",
    ).replace(
        'reward: {source: topic, topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[0]", name: reward}',
        "reward: {source: success}",
    )
    assert "success: {topic: /done" in text and "source: success" in text
    return bb.write_spec(tmp_path, text)


def _tick(episode: int, k: int) -> int:
    """Stamp of state k of `episode` in bb.recording (each episode is followed by one reset period)."""
    return bb.T0 + episode * (STATES + 1) * bb.PERIOD + k * bb.PERIOD


def _flags(msgtype: str, events: list[tuple[int, float | None]]) -> list[bb.Record]:
    """Unstamped /done messages logged at the given times (value None: an Empty)."""
    types = bb.TS.types
    return [bb.Record(log, "/done", types[msgtype]() if value is None else types[msgtype](data=value))
            for log, value in events]


def _bag(tmp_path: Path, name: str, msgtype: str | None, events: list[tuple[int, float | None]],
         episodes: range = range(EPISODES), task_state: bool = True) -> Path:
    """The tiny recording with /done; without `task_state` no /task_state either (episodes split where
    the commands pause), as fdq-inspect must then find the success on /done."""
    base = bb.recording([bb.Episode(states=STATES, commands=STATES - 1) for _ in range(EPISODES)])
    first, last = _tick(episodes.start, 0), _tick(episodes.stop - 1, STATES)
    records = [r for r in base if first <= r.log <= last + bb.PERIOD and (task_state or r.topic != "/task_state")]
    types = {k: v for k, v in bb.TYPES.items() if task_state or k != "/task_state"}
    if msgtype is not None:
        types["/done"] = msgtype
        records = sorted(records + _flags(msgtype, events))
    return bb.write_rosbags(tmp_path / name, records, types=types)


def _episodes(path: Path) -> list[tuple[int, bool, float]]:
    """Per dataset episode: (transitions, last one terminal, reward sum)."""
    with h5py.File(path, "r") as f:
        ids, terminals, rewards = f["episode_ids"][()], f["terminals"][()], f["rewards"][()]
    return [(int((ids == e).sum()), bool(terminals[ids == e][-1]), float(rewards[ids == e].sum()))
            for e in np.unique(ids)]


def test_a_success_published_once_and_never_unset_ends_only_its_own_episode(tmp_path):
    # True once, 3 ms after the state that follows episode 0's last command; nothing else ever.
    bag = _bag(tmp_path, "bag", BOOL, [(_tick(0, STATES - 1) + 3_000_000, True)])
    spec = _spec(tmp_path, f"{{topic: /done, type: {BOOL}, field: data}}")
    report = convert_bags([bag], spec, tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == [(5, True, 1.0), (5, False, 0.0), (5, False, 0.0)]
    assert (report.kept, report.successes, report.terminals, report.timeouts) == (15, 1, 1, 2)


def test_an_enumerated_task_state_counts_only_its_success_value_reported_after_the_last_command(tmp_path):
    # 0 while running; the verdict (1 succeeded, 2 failed) 60 ms after the state that follows the
    # last command (later than that state, so only "until the next episode" finds it), held through the
    # reset; 0 again at the next episode's first state.
    bag = _bag(tmp_path, "bag", UINT8, _verdicts())
    spec = _spec(tmp_path, f"{{topic: /done, type: {UINT8}, field: data, value: 1}}")
    convert_bags([bag], spec, tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == [(5, True, 1.0), (5, False, 0.0), (5, False, 0.0)]
    # Without `value` any value above 0.5 is a success, the failure (2) too.
    convert_bags([bag], _spec(tmp_path, f"{{topic: /done, type: {UINT8}, field: data}}"), tmp_path / "any.hdf5")
    assert _episodes(tmp_path / "any.hdf5") == [(5, True, 1.0), (5, True, 1.0), (5, False, 0.0)]


def test_an_empty_message_is_a_success_event(tmp_path):
    bag = _bag(tmp_path, "bag", EMPTY, [(_tick(2, STATES - 1) + 3_000_000, None)])
    convert_bags([bag], _spec(tmp_path, f"{{topic: /done, type: {EMPTY}}}"), tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == [(5, False, 0.0), (5, False, 0.0), (5, True, 1.0)]


def test_a_bag_without_the_success_topic_is_an_episode_without_success(tmp_path):
    spec = _spec(tmp_path, f"{{topic: /done, type: {BOOL}, field: data}}")
    won = _bag(tmp_path, "won", BOOL, [(_tick(0, STATES - 1) + 3_000_000, True)], episodes=range(0, 1))
    lost = _bag(tmp_path, "lost", None, [], episodes=range(1, 2))
    report = convert_bags([won, lost], spec, tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == [(5, True, 1.0), (5, False, 0.0)]
    assert report.bags[0].warnings == []
    assert report.bags[1].warnings == ["no /done in this bag: its episode has no success"]
    # In no bag at all: a wrong topic name, refused with nothing written; one bag alone must have it.
    also_lost = _bag(tmp_path, "also_lost", None, [], episodes=range(2, 3))
    with pytest.raises(BagConversionError, match=r"no bag has the success topic /done .*fix success.topic"):
        convert_bags([lost, also_lost], spec, tmp_path / "none.hdf5")
    with pytest.raises(BagConversionError, match=r"needs topic\(s\) \['/done'\]"):
        convert_bags([lost], spec, tmp_path / "none.hdf5")
    assert not list(tmp_path.glob("none.hdf5*"))


@pytest.mark.parametrize(("success", "says"), [
    (f"{{topic: /done, type: {EMPTY}, value: 1}}", "success.value: a std_msgs/msg/Empty has no value"),
    (f"{{topic: /done, type: {UINT8}, field: data, value: high}}", "success.value: is 'high'"),
    (f"{{topic: /done, type: {UINT8}, field: data, held: true}}", "it takes topic, type, field, name, value"),
])
def test_bad_success_entries_are_one_clear_error(tmp_path, success, says):
    data = yaml.safe_load(_spec(tmp_path, success).read_text())
    with pytest.raises(TaskSpecError) as err:
        parse_task_spec(data)
    assert says in str(err.value)


def _verdicts() -> list[tuple[int, float | None]]:
    """0 at every state; after the last command, episode 0's verdict 1 (succeeded), episode 1's 2
    (failed), each held through the reset; episode 2 still running (0) at the end."""
    events: list[tuple[int, float | None]] = []
    for episode, verdict in enumerate((1, 2, 0)):
        events += [(_tick(episode, k) + 3_000_000, 0) for k in range(STATES)]
        if verdict:
            events.append((_tick(episode, STATES - 1) + 60_000_000, verdict))
    return sorted(events)


@pytest.mark.parametrize(("msgtype", "events", "entry", "expected"), [
    (EMPTY, [(_tick(2, STATES - 1) + 3_000_000, None)], {"topic": "/done", "type": EMPTY},
     [(5, False, 0.0), (5, False, 0.0), (5, True, 1.0)]),
    (BOOL, [(_tick(0, STATES - 1) + 3_000_000, True)], {"topic": "/done", "type": BOOL, "field": "data"},
     [(5, True, 1.0), (5, False, 0.0), (5, False, 0.0)]),
])
def test_inspect_drafts_an_event_success_that_converts_as_written(tmp_path, msgtype, events, entry, expected):
    bag = _bag(tmp_path, "bag", msgtype, events, task_state=False)
    text = inspect_bags([bag]).draft_spec()
    assert yaml.safe_load(text)["success"] == entry and "PLACEHOLDER" not in text
    (tmp_path / "draft.yaml").write_text(text)
    convert_bags([bag], tmp_path / "draft.yaml", tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == expected


def test_inspect_drafts_an_enumerated_task_state_with_its_success_code(tmp_path):
    bag = bb.write_rosbags(tmp_path / "bag", sorted(
        [r for r in bb.recording([bb.Episode(states=STATES, commands=STATES - 1) for _ in range(EPISODES)])
         if r.topic != "/task_state"]
        + [bb.Record(log, "/task_result", bb.TS.types[UINT8](data=v)) for log, v in _verdicts()]),
        types={**{k: v for k, v in bb.TYPES.items() if k != "/task_state"}, "/task_result": UINT8})
    text = inspect_bags([bag]).draft_spec()
    assert yaml.safe_load(text)["success"] == {"topic": "/task_result", "type": UINT8, "field": "data", "value": 1}
    assert "an enumerated task state: success is value 1 (GUESS" in text
    (tmp_path / "draft.yaml").write_text(text)
    convert_bags([bag], tmp_path / "draft.yaml", tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == [(5, True, 1.0), (5, False, 0.0), (5, False, 0.0)]


WALL = 1_700_000_000 * 1_000_000_000  # the logger's wall clock; the header stamps are sim time (from 1 s)


def _sim_time_bag(tmp_path: Path, task_state: bool = True) -> Path:
    """The tiny recording logged on the wall clock (header stamps stay sim time, as under use_sim_time),
    with an unstamped Bool success on episode 0, logged 3 ms after the state after its last command."""
    base = bb.recording([bb.Episode(states=STATES, commands=STATES - 1) for _ in range(EPISODES)])
    records = [bb.Record(r.log + WALL, r.topic, r.msg) for r in base if task_state or r.topic != "/task_state"]
    records += _flags(BOOL, [(WALL + _tick(0, STATES - 1) + 3_000_000, True)])
    types = {**{k: v for k, v in bb.TYPES.items() if task_state or k != "/task_state"}, "/done": BOOL}
    return bb.write_rosbags(tmp_path / "sim_time", sorted(records), types=types)


def test_sim_time_stamps_with_a_success_by_receive_time_are_refused_not_mislabelled(tmp_path):
    """Before: exit 0 with the success on no episode's steps (a probe's Gazebo-shaped bag lost both of its
    successes and labelled a failed episode a success)."""
    bag = _sim_time_bag(tmp_path)
    spec = _spec(tmp_path, f"{{topic: /done, type: {BOOL}, field: data}}")
    with pytest.raises(BagConversionError, match=r"header stamps of /cmd, /eef, /js, /task_state are on another clock .* /done is "
                                                 r"placed by receive time.*set alignment.stamp: log") as err:
        convert_bags([bag], spec, tmp_path / "out.hdf5")
    assert "\n" not in str(err.value) and not list(tmp_path.glob("out.hdf5*"))
    logged = spec.read_text().replace("alignment: {stamp: header,", "alignment: {stamp: log,")
    convert_bags([bag], bb.write_spec(tmp_path / "..", logged), tmp_path / "logged.hdf5")
    assert _episodes(tmp_path / "logged.hdf5") == [(5, True, 1.0), (5, False, 0.0), (5, False, 0.0)]


def test_inspect_drafts_receive_time_for_sim_time_stamps_beside_an_unstamped_success(tmp_path):
    bag = _sim_time_bag(tmp_path, task_state=False)
    text = inspect_bags([bag]).draft_spec()
    assert yaml.safe_load(text)["alignment"]["stamp"] == "log"
    (tmp_path / "draft.yaml").write_text(text)
    convert_bags([bag], tmp_path / "draft.yaml", tmp_path / "out.hdf5")
    assert _episodes(tmp_path / "out.hdf5") == [(5, True, 1.0), (5, False, 0.0), (5, False, 0.0)]
