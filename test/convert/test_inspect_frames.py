"""fdq-inspect drafts `frame_id` from the header frames a bag's stamped topics carry: the one frame seen
(GUESS) on each stamped feature and stamped command part, a NOTE and no key where a topic uses several,
a commented-out example for a TwistStamped command sent without a frame (moveit_servo rejects those)."""

from __future__ import annotations

from pathlib import Path

import bag_builder as bb
import yaml
from test_inspect_roles import ARM, TRACKER, write_cell

from fdq_ros.convert.inspect import inspect_bags
from fdq_ros.spec.task_spec import parse_task_spec


def test_the_cells_draft_names_each_stamped_topics_frame(tmp_path: Path) -> None:
    root = tmp_path / "episodes"
    write_cell(root, episodes=2, steps=30)
    text = inspect_bags([root]).draft_spec()
    data = yaml.safe_load(text)
    arm, gripper = data["command"]
    assert arm["frame_id"] == "panda_link0" and "frame_id" not in gripper  # the Float64 has no header
    frames = {f["topic"]: f.get("frame_id") for f in data["observation"] if "topic" in f}
    assert frames == {"/joint_states": "panda_link0", TRACKER: "world"}
    assert "GUESS: the one header.frame_id seen" in text
    spec = parse_task_spec(data, source="draft")
    assert spec.command.parts[0].frame_id == "panda_link0"
    assert spec.observation_layout[TRACKER].frame_id == "world"
    assert ARM == spec.command.topic


def test_a_topic_in_several_frames_gets_a_note_and_no_frame_id(tmp_path: Path) -> None:
    records = []
    for r in bb.standard_recording():
        if r.topic == "/eef" and (r.log // bb.PERIOD) % 2:
            r.msg.header.frame_id = "camera"
        if r.topic == "/cmd":
            r.msg.header.frame_id = ""
        records.append(r)
    bag = bb.write_rosbags(tmp_path / "bag", records)
    text = inspect_bags([bag]).draft_spec()
    data = yaml.safe_load(text)
    eef = [f for f in data["observation"] if f.get("topic") == "/eef"]
    assert eef and all("frame_id" not in f for f in eef)
    assert "# NOTE: /eef uses 2 frames ('camera', 'world'): no frame_id drafted" in text
    assert "frame_id" not in data["command"]  # a JointState command sent without a frame: nothing to guess
    js = [f for f in data["observation"] if f.get("topic") == "/js"]
    assert js and all(f["frame_id"] == "world" for f in js)
    parse_task_spec(data, source="draft")


def test_a_servo_command_without_a_frame_gets_a_commented_out_frame_id() -> None:
    from test_inspect_roles import _summary

    from fdq_ros.convert.inspect.commands import frame_entries
    from fdq_ros.convert.inspect.dump import dump

    twist = _summary(ARM, "geometry_msgs/msg/TwistStamped", content={"frames": [""]})
    (entry,) = frame_entries(twist, command=True)
    assert dump([entry]).startswith('# frame_id: "base_link"   # its commands carry an empty header.frame_id')
    assert frame_entries(_summary("/x", "geometry_msgs/msg/PoseStamped", content={"frames": [""]})) == []
    assert frame_entries(_summary("/g", "std_msgs/msg/Float64"), command=True) == []
