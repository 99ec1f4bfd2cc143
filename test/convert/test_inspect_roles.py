"""fdq-inspect reads a real cell by role, not by rate alone (issue 37): on one-bag-per-episode bags shaped
like an arm cell (the driver's /joint_states at 100 Hz, the end effector only in /tf, a 15 Hz tracker
40 ms late with drops, the arm commanded as a MoveIt Servo TwistStamped, the gripper as an unstamped
Float64, success one Bool at the success step, no episode topic) the draft takes the twist and the
gripper as two command parts, /joint_states as state, the Bool as success, one bag as one episode;
--command is repeatable and takes unstamped types; lying stamps are counted per topic."""

from __future__ import annotations

import json
import math
from pathlib import Path

import bag_builder as bb
import numpy as np
import pytest
import yaml

from fdq_ros.convert.inspect import inspect_bags, main
from fdq_ros.convert.inspect.commands import bounds, part_fields, round_up
from fdq_ros.convert.inspect.roles import command_candidates, guess_success
from fdq_ros.convert.inspect.statistics import TopicSummary

TS = bb.TS
T0 = 1_700_000_000 * 10**9  # wall-clock stamps, as a real cell's
MS = 1_000_000
ARM = "/servo_node/delta_twist_cmds"
GRIPPER = "/gripper/command"
TRACKER = "/tracker/object_pose"
DONE = "/task/done"
JOINTS = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]
CELL_TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    TRACKER: "geometry_msgs/msg/PoseStamped",
    ARM: "geometry_msgs/msg/TwistStamped",
    GRIPPER: "std_msgs/msg/Float64",
    DONE: "std_msgs/msg/Bool",
}


def _header(ns: int, frame: str = "") -> object:
    return TS.types["std_msgs/msg/Header"](stamp=TS.types["builtin_interfaces/msg/Time"](
        sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)


def _vec(cls: str, *xyz: float) -> object:
    return TS.types[cls](*xyz)


def _transform(stamp: int, parent: str, child: str, xyz: tuple[float, float, float]) -> object:
    tr = TS.types["geometry_msgs/msg/Transform"](translation=_vec("geometry_msgs/msg/Vector3", *xyz),
                                                 rotation=_vec("geometry_msgs/msg/Quaternion", 0.0, 0.0, 0.0, 1.0))
    return TS.types["geometry_msgs/msg/TransformStamped"](header=_header(stamp, parent), child_frame_id=child,
                                                          transform=tr)


def _tf(*transforms: object) -> object:
    return TS.types["tf2_msgs/msg/TFMessage"](transforms=list(transforms))


def _episode(k_ep: int, steps: int, success: bool, rng: np.random.Generator, lying: int) -> list[bb.Record]:
    """One episode's messages as an arm cell's logger records them (the module docstring)."""
    t0 = T0 + k_ep * 100 * 10**9
    out = [bb.Record(t0 - 300 * MS, "/tf_static",
                     _tf(_transform(t0 - 300 * MS, "world", "panda_link0", (-0.5, 0.0, 0.9))))]
    end = t0 + steps * 50 * MS
    for j, t in enumerate(range(t0 - 200 * MS, end + 100 * MS, 10 * MS)):  # the driver: 100 Hz
        stamp = t + int(rng.integers(0, 300_000))
        q = [0.1 * math.sin(0.01 * j + i) for i in range(9)]
        out.append(bb.Record(stamp + MS, "/joint_states", TS.types["sensor_msgs/msg/JointState"](
            header=_header(stamp, "panda_link0"), name=JOINTS, position=np.array(q), velocity=np.zeros(9),
            effort=np.zeros(0))))
        out.append(bb.Record(stamp + 1_500_000, "/tf", _tf(_transform(stamp, "panda_link0", "panda_hand",
                                                                      (0.3 + q[0], q[1], 0.5)))))
    captures = list(range(t0 - 200 * MS + int(rng.integers(0, 66 * MS)), end, 66_666_667))  # 15 Hz
    drop = set(rng.choice(np.arange(1, len(captures) - 1), size=max(1, round(0.05 * len(captures))),
                          replace=False).tolist())
    liars = set(sorted(set(range(2, len(captures) - 2, 5)) - drop)[:lying])  # apart from each other
    for i, c in enumerate(captures):
        if i in drop:
            continue
        stamp = c - 10**9 if i in liars else c  # a lying stamp: 1 s off the capture
        pose = TS.types["geometry_msgs/msg/Pose"](position=_vec("geometry_msgs/msg/Point", 0.5, 0.01 * i, 0.82),
                                                  orientation=_vec("geometry_msgs/msg/Quaternion", 0.0, 0.0, 0.0, 1.0))
        out.append(bb.Record(c + 40 * MS + int(rng.integers(0, 2 * MS)), TRACKER,
                             TS.types["geometry_msgs/msg/PoseStamped"](header=_header(stamp, "world"), pose=pose)))
    for k in range(steps):  # the policy: 20 Hz
        tick = t0 + k * 50 * MS
        lin = [0.3 * math.sin(0.2 * k + a) for a in range(3)]
        twist = TS.types["geometry_msgs/msg/Twist"](linear=_vec("geometry_msgs/msg/Vector3", *lin),
                                                    angular=_vec("geometry_msgs/msg/Vector3", 0.0, 0.0,
                                                                 1.5 * math.sin(0.1 * k)))
        out.append(bb.Record(tick + 3 * MS, ARM, TS.types["geometry_msgs/msg/TwistStamped"](
            header=_header(tick, "panda_link0"), twist=twist)))
        out.append(bb.Record(tick + 5 * MS, GRIPPER, TS.types["std_msgs/msg/Float64"](data=0.8 if k >= steps // 2 else 0.0)))
    if success:
        out.append(bb.Record(t0 + (steps - 1) * 50 * MS + 4 * MS, DONE, TS.types["std_msgs/msg/Bool"](data=True)))
    return sorted(out)


def write_cell(root: Path, episodes: int = 3, steps: int = 60, lying: int = 0, seed: int = 0) -> list[Path]:
    """One sqlite3 bag per episode (every topic's connection in each, as a recorder writes them);
    episode 1 fails (no /task/done message); `lying` tracker stamps 1 s off in episode 0."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    for e in range(episodes):
        records = _episode(e, steps, e != 1, rng, lying if e == 0 else 0)
        paths.append(bb.write_rosbags(root / f"episode_{e:03d}", records, storage="sqlite3", types=CELL_TOPICS))
    return paths


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    root = tmp_path_factory.mktemp("cell") / "episodes"
    write_cell(root)
    return root, inspect_bags([root])


def _parse(text: str):
    from fdq_ros.spec.task_spec import parse_task_spec

    return parse_task_spec(yaml.safe_load(text), source="draft")


def test_the_cell_is_read_by_role(cell):
    """The twist arm (stamped, 20 Hz) is the step part, the Float64 gripper the second part; the 100 Hz
    driver JointState is state; the Bool is success; there is no episode topic."""
    _root, s = cell
    g = s.guess
    assert [(p.name, p.topic, p.type) for p in g.parts] == [
        ("arm", ARM, "geometry_msgs/msg/TwistStamped"), ("gripper", GRIPPER, "std_msgs/msg/Float64")]
    assert g.command == ARM and g.control_rate_hz == 20.0
    assert "step part" in g.parts[0].why and "no header stamp" in g.parts[1].why
    assert set(g.state) == {"/joint_states"} and "not a command" in g.state["/joint_states"]
    assert "joint_states" in g.state["/joint_states"] and "100 Hz" in g.state["/joint_states"]
    assert g.success == DONE and g.successes == 2 and "(done)" in g.success_why
    assert "once per episode" in g.success_why and g.episode is None
    assert [(c.parent, c.child) for c in g.tf_chains] == [("world", "panda_hand")]
    text = s.format()
    assert f"arm: {ARM}" in text and f"gripper: {GRIPPER}" in text
    assert "state: /joint_states: GUESS: the robot's state, not a command" in text
    assert f"success: {DONE} (std_msgs/msg/Bool, unstamped, set 2 time(s)): GUESS" in text
    assert "episode: no episode topic: one bag is one episode" in text


def test_the_cells_draft_has_two_parts_with_axes_bounds_and_timing(cell):
    _root, s = cell
    text = s.draft_spec()
    data = yaml.safe_load(text)
    arm, gripper = data["command"]
    assert arm["name"] == "arm" and arm["topic"] == ARM
    assert arm["fields"] == ["twist.linear.x", "twist.linear.y", "twist.linear.z",
                             "twist.angular.x", "twist.angular.y", "twist.angular.z"]
    assert arm["axes"] == ["linear_x", "linear_y", "linear_z", "angular_x", "angular_y", "angular_z"]
    # |linear| <= 0.3 -> 0.5; angular x, y never moved -> 1; |angular z| <= 1.5 -> 2
    assert arm["high"] == [0.5, 0.5, 0.5, 1.0, 1.0, 2.0] and arm["low"] == [-0.5, -0.5, -0.5, -1.0, -1.0, -2.0]
    # The twist's zero stops the arm; a gripper's 0 is a position (open or closed): no safe_command, so
    # the policy node holds its last command (it had drafted 0.0, which dropped a lifted cube).
    assert arm["safe_command"] == [0.0] * 6
    assert gripper == {"name": "gripper", "topic": GRIPPER, "type": "std_msgs/msg/Float64", "fields": ["data"],
                       "axes": ["gripper"], "low": -1.0, "high": 1.0}
    assert "NOTE: no safe_command: a position target" in text
    a = data["alignment"]
    assert a["step_part"] == "arm" and a["topics"][GRIPPER]["stamp"] == "log"
    assert 0.05 <= a["topics"][GRIPPER]["max_age_s"] <= 0.1  # covers its 50 ms period
    assert a["topics"][TRACKER]["delay_s"] >= 0.04  # 40 ms late
    assert data["episode"] == {"source": "bag"}
    assert data["success"] == {"topic": DONE, "type": "std_msgs/msg/Bool", "field": "data"}
    assert [f["name"] for f in data["observation"][:2]] == ["joint_states_position", "joint_states_velocity"]
    assert {"tf": {"parent": "world", "child": "panda_hand"}}.items() <= data["observation"][-2].items()
    assert "# /joint_states: GUESS: the robot's state, not a command" in text
    assert "rounded up to 1, 2, 2.5 or 5 x 10^k" in text and "GUESS: the gripper part" in text
    assert "it counts in the episode it is published in (or right after its last command)" in text


def test_the_cells_draft_parses(cell):
    _root, s = cell
    spec = _parse(s.draft_spec())
    assert [(p.name, p.topic, p.stamped) for p in spec.command.parts] == [("arm", ARM, True),
                                                                          ("gripper", GRIPPER, False)]
    assert spec.command.topic == ARM and spec.command.dim == 7 and spec.act_dim == 7
    assert spec.command.axis_names == ["linear_x", "linear_y", "linear_z", "angular_x", "angular_y", "angular_z",
                                       "gripper"]
    assert spec.episode is None and spec.success.topic == DONE
    assert spec.alignment.topics[GRIPPER].stamp == "log"
    assert "/joint_states" in spec.observation_topics


def test_the_unedited_cell_draft_converts_to_what_was_sent(cell, tmp_path):
    """Every step of the arm, paired with the gripper command sent with it; the Bool ends the two
    successful episodes (their last step is the success step)."""
    import h5py

    from fdq_ros.convert.converter import convert_bags

    root, s = cell
    _parse(s.draft_spec())
    draft = tmp_path / "draft.yaml"
    draft.write_text(s.draft_spec())
    report = convert_bags(sorted(root.iterdir()), draft, tmp_path / "cell.hdf5")
    assert report.episodes == 3 and report.successes == 2 and report.kept >= 3 * 60 - 2, report.format()
    with h5py.File(tmp_path / "cell.hdf5") as f:
        actions, stamps, terminals = f["actions"][()], f["stamps_ns"][()], f["terminals"][()]
    k = ((stamps - T0) % (100 * 10**9)) // (50 * MS)
    np.testing.assert_allclose(actions[:, 0], 0.3 * np.sin(0.2 * k), atol=1e-6)
    np.testing.assert_allclose(actions[:, 5], 1.5 * np.sin(0.1 * k), atol=1e-6)
    np.testing.assert_array_equal(actions[:, 6], np.where(k >= 30, 0.8, 0.0).astype(np.float32))
    assert int(terminals.sum()) == 2


def test_command_is_repeatable_in_order_and_takes_unstamped_types(cell, tmp_path, capsys):
    root, _s = cell
    draft = tmp_path / "d.yaml"
    assert main([str(root), "--command", GRIPPER, "--command", ARM, "--spec-out", str(draft)]) == 0
    out = capsys.readouterr().out
    assert "command: 2 parts at 20 Hz" in out and "given with --command: the step part" in out
    data = yaml.safe_load(draft.read_text())
    assert [p["topic"] for p in data["command"]] == [GRIPPER, ARM]  # the order given
    assert [p["name"] for p in data["command"]] == ["gripper", "arm"] and data["alignment"]["step_part"] == "gripper"
    assert _parse(draft.read_text()).command.axis_names[0] == "gripper"
    # one unstamped part alone: the one-topic form, its steps at its receive times
    assert main([str(root), "--command", GRIPPER, "--spec-out", str(draft)]) == 0
    data = yaml.safe_load(draft.read_text())
    assert data["command"]["topic"] == GRIPPER and data["command"]["fields"] == ["data"]
    assert ARM not in [f.get("topic") for f in data["observation"]]
    assert _parse(draft.read_text()).command.parts[0].stamped is False
    capsys.readouterr()
    assert main([str(root), "--command", ARM, "--command", ARM]) == 2
    assert f"--command {ARM}: given twice" in capsys.readouterr().err
    assert main([str(root), "--command", "/joint_states", "--command", DONE]) == 2
    assert "std_msgs/msg/Bool is not a command type" in capsys.readouterr().err


def test_lying_stamps_are_counted_per_topic(tmp_path):
    root = tmp_path / "liar"
    write_cell(root, lying=3, steps=40)
    s = inspect_bags([root])
    assert s.totals[TRACKER].lying_stamps == 3 and s.bags[0].topics[TRACKER].lying_stamps == 3
    assert s.bags[1].topics[TRACKER].lying_stamps == 0
    assert s.totals[TRACKER].lying_max_s == pytest.approx(1.0, abs=0.01)
    assert s.totals["/joint_states"].lying_stamps == 0 and s.totals[GRIPPER].lying_stamps is None
    assert s.tf[1].stats.lying_stamps == 0  # tf edges: per-transform stamps, judged alike
    note = next(n for n in s.notes if n.startswith(f"{TRACKER}: 3 lying stamp(s)"))
    assert "more than 0.25 s (--max-stamp-skew; left out of its rate, gaps and latency" in note
    liar, honest = s.bags[0].topics[TRACKER], s.bags[1].topics[TRACKER]
    assert liar.gaps == 0 and liar.latency_p95_ms < 45.0 and abs(liar.rate_hz - 15.0) < 0.1  # liars left out
    assert liar.missed >= 3 and honest.missed >= 1  # a liar's place counts as missing, like a drop
    row = next(line for line in s.format().splitlines() if line.strip().startswith(TRACKER))
    assert row.split()[-1] == "3"
    assert "# NOTE: /tracker/object_pose: 3 lying stamp(s)" in s.draft_spec()
    js = tmp_path / "s.json"
    assert main([str(root), "--json", str(js), "--max-stamp-skew", "2"]) == 0
    data = json.loads(js.read_text())
    assert data["settings"]["max_stamp_skew_s"] == 2.0 and data["lying_stamps"][TRACKER] == 0
    assert data["total"]["topics"][TRACKER]["lying_stamps"] == 0
    assert data["lying_stamps"][TRACKER] == inspect_bags([root], max_stamp_skew_s=2.0).totals[TRACKER].lying_stamps
    assert main([str(root), "--max-stamp-skew", "0"]) == 2


def test_stamps_on_another_clock_are_not_judged_and_said_once(tmp_path):
    """fdq's own bags: sim-time stamps, wall-clock receive times: one note, one draft comment, no
    lying-stamp count (None), and the command's holes at episode resets are not drops."""
    from dataclasses import replace

    episodes = [bb.Episode(states=8, commands=7, success_at=7), bb.Episode(states=8, commands=7),
                bb.Episode(states=8, commands=7, drop={("/eef", 3)})]
    records = [replace(r, log=r.log + 1_700_000_000 * 10**9) for r in bb.recording(episodes)]
    s = inspect_bags([bb.write_rosbags(tmp_path / "simtime", records)])
    assert all(s.totals[t].lying_stamps is None for t in ("/eef", "/js", "/cmd", "/task_state"))
    clock = [n for n in s.notes if "different clocks" in n]
    assert len(clock) == 1 and "lying stamps are not judged" in clock[0]
    assert s.draft_spec().count("another clock") == 1
    # the commands pause 3 periods at each reset (the terminal state has none, sim time skips one):
    # the episodes' ends, not 2 x 2 dropped commands; the dropped /eef message is still a drop
    assert s.totals["/cmd"].periodic and s.totals["/cmd"].missed == 0 and s.totals["/cmd"].boundary_holes == 2
    assert s.totals["/js"].missed == 0 and s.totals["/eef"].missed == 1
    assert [n for n in s.notes if "messages missing" in n] == [
        "/eef: about 1 messages missing (4.2%): holes of 1.5-3 periods"]
    assert "not counted as missing: /cmd 2, /eef 2, /js 2, /task_state 2" in s.format()
    assert s.guess.command == "/cmd" and set(s.guess.state) == {"/js"}


def _summary(topic: str, msgtype: str, **kw: object) -> TopicSummary:
    base: dict = dict(topic=topic, type=msgtype, count=100, stamped=False, period_from="log", periodic=True,
                      rate_hz=20.0, period_s=0.05, jitter_ms=0.1, latency_ms=None, latency_p95_ms=None,
                      latency_min_ms=None, largest_gap_s=0.05, gaps=0, missed=0, out_of_order=0, zero_stamps=0,
                      start_ns=0, end_ns=5 * 10**9, first_stamp_ns=None, last_stamp_ns=None)
    base.update(kw)
    return TopicSummary(**base)


def test_command_rules_read_type_and_name():
    js = "sensor_msgs/msg/JointState"
    topics = [
        _summary("/joint_states", js, rate_hz=100.0, content={"names": JOINTS}),
        _summary("/arm/joint_command", js, content={"names": JOINTS[:7]}),
        _summary("/gripper/position", "std_msgs/msg/Float64"),  # a reading
        _summary("/gripper_controller/command", "std_msgs/msg/Float64"),
        _summary("/reward", "std_msgs/msg/Float64"),
        _summary("/cmd_vel", "geometry_msgs/msg/Twist"),
        _summary("/arm_controller/joint_trajectory", "trajectory_msgs/msg/JointTrajectory"),
        _summary("/task_state", js, content={"names": ["success", "episode"]}),
    ]
    got = [s.topic for s in command_candidates({s.topic: s for s in topics})]
    assert got == ["/cmd_vel", "/arm/joint_command", "/gripper_controller/command", "/arm_controller/joint_trajectory"]


def test_success_rules_read_type_name_and_timing():
    flag = _summary("/task/complete", "std_msgs/msg/UInt8", periodic=False, count=2,
                    content={"values": {"data": {"rises": 2, "nonzero": 2, "distinct": [1.0]}}})
    goal_id = _summary("/goal", "std_msgs/msg/Int32", content={"values": {"data": {"distinct": list(range(9))}}})
    episode_done = _summary("/episode_done", "std_msgs/msg/Bool", periodic=False, count=3)
    topic, why, note, code = guess_success({s.topic: s for s in (goal_id, episode_done, flag)}, episodes=3)
    assert topic == "/task/complete" and "(complete)" in why and "once per episode" in why and not note
    assert code is None
    busy = _summary("/success", "std_msgs/msg/Bool", content={"values": {"data": {"rises": 40, "nonzero": 50}}})
    topic, _why, note, _code = guess_success({"/success": busy}, episodes=3)
    assert topic == "/success" and "not the timing of a success flag" in note
    empty = _summary("/done", "std_msgs/msg/Empty", periodic=False, count=2)
    topic, _why, note, code = guess_success({"/done": empty}, episodes=3)
    assert topic == "/done" and not note and code is None  # each message is a success: nothing to read
    # An integer of a few codes named like a task state: after every flag, its smallest code above 0.
    state = _summary("/cell/task_status", "std_msgs/msg/UInt8", content={"values": {"data": {"distinct": [0.0, 2.0, 3.0]}}})
    topic, _why, note, code = guess_success({s.topic: s for s in (state, goal_id)}, episodes=3)
    assert topic == "/cell/task_status" and code == 2.0 and "an enumerated task state: success is value 2" in note
    topic, _why, _note, code = guess_success({s.topic: s for s in (state, flag)}, episodes=3)
    assert topic == "/task/complete" and code is None


def test_bounds_round_up_or_keep_the_normalised_range():
    assert [round_up(x) for x in (0.3, 1.5, 2.2, 3.0, 7.0, 12.0, 0.04)] == [0.5, 2.0, 2.5, 5.0, 10.0, 20.0, 0.05]
    assert bounds([-0.2, 0.0], [0.9, 0.5], 2)[:2] == (-1.0, 1.0)
    low, high, why = bounds([-2.2, 0.1, 0.0], [1.0, 40.0, 0.0], 3)
    assert low == [-2.5, 0.0, -1.0] and high == [2.5, 50.0, 1.0] and "symmetric" in why
    assert bounds(None, None, 3)[:2] == (-1.0, 1.0)
    f = part_fields(_summary("/x", "std_msgs/msg/Float64MultiArray", content={"length": 2}), "hand")
    assert f.fields == ["data[0]", "data[1]"] and f.axes == ["hand[0]", "hand[1]"]
    f = part_fields(_summary("/t", "trajectory_msgs/msg/JointTrajectory", content={"length": 2, "names": ["a", "b"]}),
                    "arm")
    assert f.fields == ["points[0].positions[0]", "points[0].positions[1]"] and f.names == ["a", "b"]



@pytest.mark.parametrize(("msgtype", "topic", "fields", "normalised", "stops"), [
    ("std_msgs/msg/Float64MultiArray", "/forward_position_controller/commands", ["data[0]"], False, False),
    ("std_msgs/msg/Float64MultiArray", "/forward_velocity_controller/commands", ["data[0]"], False, True),
    ("geometry_msgs/msg/TwistStamped", "/servo_node/delta_twist_cmds", ["twist.linear.x"], False, True),
    ("sensor_msgs/msg/JointState", "/joint_command", ["velocity[0]"], False, True),
    ("std_msgs/msg/Float64", "/gripper/command", ["data"], True, False),
    ("sensor_msgs/msg/JointState", "/cmd", ["position[0]"], True, True),  # normalised OSC deltas
])
def test_a_safe_command_is_drafted_only_where_zero_stops(msgtype, topic, fields, normalised, stops):
    """A position target's 0 is a pose (a probe's 6-joint arm was sent to the zero pose when stale)."""
    from fdq_ros.convert.inspect.commands import moves_at_rest_zero

    assert moves_at_rest_zero(msgtype, topic, fields, normalised) is stops
