"""fdq-inspect on bags shaped like a real cell's (test/robot_bags.py): rates, latency, drop holes,
unstamped topics, one-bag-per-episode folders, the draft task spec (it must parse), bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest
import robot_bags as rb
import yaml

from fdq_ros.convert.converter import BagConversionError, convert_bags
from fdq_ros.convert.inspect import PLACEHOLDER_TOPIC, inspect_bags, main
from fdq_ros.spec.task_spec import TopicTiming, load_task_spec, parse_task_spec


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """One bag, 6 episodes (4 successes)."""
    gt = rb.write_robot_bag(tmp_path_factory.mktemp("insp") / "cell", episodes=6, seed=3)
    return gt, inspect_bags(gt.bags)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A folder with one bag per episode, with tf."""
    root = tmp_path_factory.mktemp("insp_eps") / "episodes"
    gt = rb.write_robot_bag(root, episodes=5, seed=11, layout="per_episode", tf=True)
    return gt, inspect_bags([root])


def test_rates_jitter_and_latency(single):
    _gt, s = single
    t = s.totals
    for topic in ("/joint_states", "/eef_pose", "/cmd", "/success"):
        assert t[topic].periodic and abs(t[topic].rate_hz - 20.0) < 0.3, topic
    assert abs(t["/vision/cube_pose"].rate_hz - 10.0) < 0.2
    assert t["/joint_states"].period_from == "header" and t["/success"].period_from == "log"
    assert 2.0 < t["/joint_states"].jitter_ms < 4.0  # 2 ms stamp jitter: sqrt(2) x 2 ms on the period
    assert t["/cmd"].jitter_ms < 0.1  # stamped exactly at the ticks
    v = t["/vision/cube_pose"]
    assert abs(v.latency_ms - 30.0) < 0.5 and 30.0 < v.latency_p95_ms < 33.0
    assert 1.0 < t["/joint_states"].latency_ms < 2.0 and 4.0 < t["/cmd"].latency_ms < 5.5
    assert s.guess.command == "/cmd" and s.guess.control_rate_hz == 20.0


def test_unstamped_topics_are_flagged(single):
    _gt, s = single
    t = s.totals
    assert not t["/success"].stamped and not t["/episode"].stamped and t["/eef_pose"].stamped
    assert t["/success"].latency_ms is None
    assert not t["/episode"].periodic  # once per episode: events, not a rate
    text = s.format()
    assert "no header stamp (only the receive time places them): /episode, /success" in text
    assert "/episode: irregular (6 messages" in text
    row = next(line for line in text.splitlines() if line.strip().startswith("/success"))
    assert " none " in row


def test_gaps_in_one_bag_are_the_episode_resets(single):
    gt, s = single
    for topic in ("/joint_states", "/cmd", "/success"):
        assert s.totals[topic].gaps == len(gt.episodes) - 1, topic
        assert abs(s.totals[topic].largest_gap_s - rb.RESET_S) < 0.1
    assert "/cmd: the commands pause 5 time(s)" in s.format()
    assert s.guess.episodes == 6 and s.guess.successes == sum(gt.successes) == 4
    assert s.guess.longest_episode_steps == 80  # the failures run to the horizon


def _interior_drops(gt: rb.GroundTruth, episode: rb.EpisodeTruth) -> int:
    written = [m.stamp_ns for m in episode.messages["/vision/cube_pose"]]
    return sum(min(written) < d < max(written) for d in episode.dropped.get("/vision/cube_pose", []))


def test_drop_holes_per_bag(folder):
    gt, s = folder
    assert len(s.bags) == 5 and [b.path for b in s.bags] == [str(p) for p in gt.bags]
    seen = 0
    for bag, e in zip(s.bags, gt.episodes, strict=True):
        v = bag.topics["/vision/cube_pose"]
        expected = _interior_drops(gt, e)
        assert v.missed == expected and v.gaps == 0
        if expected:
            assert 0.18 < v.largest_gap_s < 0.22  # one capture missing: two periods
            seen += 1
        else:
            assert v.largest_gap_s < 0.15
        assert bag.topics["/joint_states"].gaps == 0 and bag.topics["/joint_states"].missed == 0
    assert seen >= 1  # the seed puts a drop inside an episode
    total = s.totals["/vision/cube_pose"]
    assert total.missed == sum(b.topics["/vision/cube_pose"].missed for b in s.bags)
    assert f"about {total.missed} messages missing" in s.format()


def test_one_bag_per_episode_folder_is_summarised(folder):
    gt, s = folder
    assert s.messages == sum(b.messages for b in s.bags)
    assert s.totals["/cmd"].count == sum(e.steps for e in gt.episodes)
    assert s.totals["/episode"].count == 5 and s.totals["/episode"].bags == 5
    assert all(b.topics["/episode"].count == 1 for b in s.bags)
    assert s.totals["/tf_static"].count == 5
    assert s.guess.episodes == 5 and s.guess.successes == sum(gt.successes)
    assert s.guess.longest_episode_steps == max(e.steps for e in gt.episodes)
    text = s.format()
    assert text.count("episode_00") == 5 and "total: 5 bags" in text
    assert "/tf_static: one message per bag" in text
    row = next(line for line in text.splitlines() if line.strip().startswith("/tf "))
    assert " per tf " in row and "/tf" not in text.split("no header stamp")[1].splitlines()[0]
    durations = [b.duration_s for b in s.bags]
    assert np.isclose(s.duration_s, sum(durations))


def test_alignment_preview_counts_stale_samples(single):
    gt, s = single
    stale = s.guess.stale_at_commands
    # the truth: at each command stamp, the age of the latest sample stamped at or before it
    ages = np.concatenate([e.age_ns("/joint_states")[: e.steps] for e in gt.episodes])
    expected = np.mean((ages < 0) | (ages > 25e6))
    assert stale["/joint_states"] == pytest.approx(expected)
    assert 0.3 < stale["/joint_states"] < 0.7  # jitter: about half the steps see the previous sample
    assert stale["/vision/cube_pose"] > 0.4  # 10 Hz: up to 100 ms old


def test_draft_spec_parses_and_marks_its_guesses(single, tmp_path):
    _gt, s = single
    text = s.draft_spec()
    spec = parse_task_spec(yaml.safe_load(text), source="draft")
    assert spec.control_rate_hz == 20.0 and spec.horizon == 80 and spec.alignment.tolerance_s == 0.025
    assert spec.command.topic == "/cmd" and spec.command.names == tuple(rb.COMMAND_NAMES)
    assert spec.act_dim == 7 and np.all(spec.command.low == -1.0) and np.all(spec.command.high == 1.0)
    assert [f.name for f in spec.observation] == [
        "eef_pose_position", "eef_pose_orientation", "joint_states_position", "joint_states_velocity",
        "vision_cube_pose_position", "vision_cube_pose_orientation"]
    assert spec.obs_dim == 3 + 4 + 9 + 9 + 3 + 4
    js = spec.observation[2]
    assert js.fields[7] == "position[7]" and js.names == tuple(rb.JOINT_NAMES)
    # unstamped success / episode: real signals, placed by receive time; no placeholder left
    assert (spec.success.topic, spec.success.type, spec.success.field) == ("/success", "std_msgs/msg/Bool", "data")
    assert (spec.episode.topic, spec.episode.type, spec.episode.field) == ("/episode", "std_msgs/msg/UInt32", "data")
    assert spec.episode_held  # 6 messages, one per episode
    assert spec.reward.source == "success"
    assert PLACEHOLDER_TOPIC not in text and "# NOTE:" not in text
    # per-topic timing from what was measured: jitter -> 1.2 periods; 10 Hz, drops, 30 ms late ->
    # 2.5 of its periods from stamp + p95 latency; the flag logged ~3 ms after its tick -> 10 ms back
    topics = spec.alignment.topics
    assert topics["/joint_states"] == topics["/eef_pose"] == TopicTiming("header", 0.06, 0.0)
    assert topics["/vision/cube_pose"] == TopicTiming("header", 0.25, 0.032)
    assert topics["/success"] == TopicTiming("log", 0.025, -0.01)
    assert "/episode" not in topics  # logged 10 ms before the episode's first tick: as is
    assert "hold up to 250 ms (5.0 control periods), count from stamp + 32 ms" in text
    assert "# /success: GUESS: no header stamp, logged 3." in text
    assert "published once per episode, held until it changes (GUESS)" in text
    assert "control_rate_hz: 20.0   # GUESS" in text
    # every non-comment key is schema: nothing invented
    path = tmp_path / "draft.yaml"
    path.write_text(text)
    assert load_task_spec(path).fingerprint() == spec.fingerprint()


def test_the_unedited_draft_converts_a_real_cells_bag(tmp_path, capsys):
    """The draft as fdq-inspect writes it, not edited, converts the realistic bag: >= 95% of the
    commands kept, every success a terminal, and the values are the ground truth under the timing
    the draft declares (the camera counted from stamp + its p95 latency)."""
    gt = rb.write_robot_bag(tmp_path / "cell", episodes=12, seed=3, sensor_lead_s=0.2)
    draft = tmp_path / "draft.yaml"
    assert main([str(gt.bags[0]), "--spec-out", str(draft)]) == 0
    assert "timing /vision/cube_pose: {max_age_s: 0.25, delay_s: 0.032}" in capsys.readouterr().out
    spec = load_task_spec(draft)
    report = convert_bags(gt.bags, draft, tmp_path / "cell.hdf5")
    steps = sum(ep.steps for ep in gt.episodes)
    assert report.kept >= 0.95 * steps, report.format()
    with h5py.File(tmp_path / "cell.hdf5") as f:
        data = {k: f[k][()] for k in f}
    assert int(data["terminals"].sum()) == report.successes == sum(gt.successes)
    assert int(data["timeouts"].sum()) == len(gt.successes) - sum(gt.successes)
    assert len(set(data["episode_ids"].tolist())) == report.episodes == len(gt.episodes)
    # values: eef position (held, no delay) and cube position (counted from stamp + delay) at each tick
    sl = spec.feature_slices
    delay = round(spec.alignment.topics["/vision/cube_pose"].delay_s * 1e9)
    by_tick = {int(t): (ep, k) for ep in gt.episodes for k, t in enumerate(ep.ticks_ns.tolist())}
    held = {id(ep): (ep.zoh("/eef_pose")[:, :3], ep.zoh("/vision/cube_pose", lag_ns=-delay)[:, :3])
            for ep in gt.episodes}
    for i, stamp in enumerate(data["stamps_ns"].tolist()):
        ep, k = by_tick[stamp]
        eef, cube = held[id(ep)]
        np.testing.assert_array_equal(data["observations"][i][sl["eef_pose_position"]], eef[k].astype(np.float32))
        np.testing.assert_array_equal(data["observations"][i][sl["vision_cube_pose_position"]],
                                      cube[k].astype(np.float32))
        np.testing.assert_array_equal(data["actions"][i], ep.actions[k].astype(np.float32))
        assert bool(data["terminals"][i]) == (ep.success and k == ep.success_step - 1)


def test_summary_names_the_tf_edges(folder, tmp_path):
    """The tree of the folder's bags: two static edges (one /tf_static message per bag), the moving
    hand at the joint states' rate, their stamps (the per-transform headers) measured like a topic's."""
    gt, s = folder
    edges = {(e.topic, e.parent, e.child): e for e in s.tf}
    assert set(edges) == {("/tf_static", "world", "panda_link0"), ("/tf_static", "world", "camera_link"),
                          ("/tf", "panda_link0", "panda_hand")}
    assert edges["/tf_static", "world", "panda_link0"].static and edges["/tf_static", "world", "panda_link0"].count == 5
    hand = edges["/tf", "panda_link0", "panda_hand"]
    assert not hand.static and hand.count == gt.count("/tf") == s.totals["/joint_states"].count
    assert abs(hand.stats.rate_hz - 20.0) < 0.3 and 2.0 < hand.stats.jitter_ms < 4.0
    assert 1.0 < hand.stats.latency_ms < 2.0  # logged 1.2 ms + |N(0, 0.3 ms)| after its stamp
    # the stamps are the transforms' headers: the joint states' stamps, as robot_bags writes them
    stamps = sorted(m.stamp_ns for m in gt.messages("/tf"))
    assert hand.stats.first_stamp_ns == stamps[0] and hand.stats.last_stamp_ns == stamps[-1]
    assert all(len(b.tf) == 3 for b in s.bags)
    text = s.format()
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("tf: "))
    assert lines[head].startswith("tf: 3 edge(s) on /tf, /tf_static (2 static, 1 dynamic), root(s) world")
    tree = lines[head + 1: head + 4]
    assert tree[0].split()[:4] == ["world", "->", "camera_link", "static"]
    assert tree[1].split()[:4] == ["world", "->", "panda_link0", "static"]
    assert tree[2].startswith("    panda_link0 -> panda_hand") and "dynamic  /tf  " in tree[2]  # one level down
    assert f"{hand.stats.rate_hz:.2f} Hz, {hand.count} transforms" in tree[2]
    assert "tf pose: panda_hand in world" in text
    js = tmp_path / "s.json"
    assert main([str(gt.bags[0].parent), "--json", str(js)]) == 0
    data = json.loads(js.read_text())
    total = {(e["topic"], e["parent"], e["child"]): e for e in data["total"]["tf"]}
    assert total["/tf", "panda_link0", "panda_hand"]["count"] == hand.count
    assert total["/tf_static", "world", "camera_link"]["static"] is True
    assert data["guess"]["tf_chains"][0]["stream"] == "tf:world->panda_hand"
    assert len(data["bags"][0]["tf"]) == 3


def _uncomment_difference(text: str) -> str:
    """The draft's commented-out difference example, taken in (what a user who wants it does)."""
    return text.replace("  # - name: ", "  - name: ").replace("  #   difference: ", "    difference: ")


def test_the_unedited_draft_converts_tf_poses_equal_to_the_truth(tmp_path):
    """A bag whose end-effector pose lives in tf: the draft looks up the moving leaf frame in the tree's
    root (world -> panda_link0 static, panda_link0 -> panda_hand dynamic), times /tf by the rule of the
    other observation topics, and converts as written to the composed truth; its commented-out
    difference example, taken in, converts to cube minus hand."""
    from real_cell import quat_matrix, truth_by_tick

    gt = rb.write_robot_bag(tmp_path / "cell", episodes=8, seed=5, tf=True, sensor_lead_s=0.2)
    text = inspect_bags(gt.bags).draft_spec()
    draft = tmp_path / "draft.yaml"
    draft.write_text(text)
    spec = load_task_spec(draft)
    tf_features = [f for f in spec.observation if f.kind == "tf"]
    assert [(f.name, f.tf, f.fields) for f in tf_features] == [
        ("panda_hand_pos", ("world", "panda_hand"), ("translation.x", "translation.y", "translation.z")),
        ("panda_hand_quat", ("world", "panda_hand"), ("rotation.x", "rotation.y", "rotation.z", "rotation.w"))]
    assert "# GUESS: panda_hand moves (/tf) and is a leaf of the tf tree" in text
    # /tf is stamped like the joint states (it is their stamps): the same rule gives the same window
    assert spec.alignment.topics["/tf"] == spec.alignment.topics["/joint_states"] == TopicTiming("header", 0.06, 0.0)
    assert {t.topic for t in spec.extra_topics}.isdisjoint({"/tf", "/tf_static"})
    assert all(f.difference is None for f in spec.observation)  # the example stays a comment
    assert "  # - name: panda_hand_to_vision_cube_pose" in text

    report = convert_bags(gt.bags, draft, tmp_path / "cell.hdf5")
    steps = sum(ep.steps for ep in gt.episodes)
    assert report.kept >= 0.95 * steps, report.format()
    with h5py.File(tmp_path / "cell.hdf5") as f:
        stamps, obs = f["stamps_ns"][()], f["observations"][()]
    truth = truth_by_tick(gt)
    sl = spec.feature_slices
    errors = [np.abs(obs[i][sl["panda_hand_pos"]] - truth[t][1]).max() for i, t in enumerate(stamps.tolist())]
    assert max(errors) < 1e-6
    for i, t in enumerate(stamps.tolist()):
        np.testing.assert_allclose(quat_matrix(obs[i][sl["panda_hand_quat"]].astype(np.float64)), truth[t][2],
                                   atol=1e-6)

    taken = tmp_path / "with_difference.yaml"
    taken.write_text(_uncomment_difference(text))
    spec2 = load_task_spec(taken)
    assert spec2.observation[-1].difference == ("vision_cube_pose_position", "panda_hand_pos")
    convert_bags(gt.bags, taken, tmp_path / "diff.hdf5")
    with h5py.File(tmp_path / "diff.hdf5") as f:
        stamps, obs = f["stamps_ns"][()], f["observations"][()]
    delay = round(spec2.alignment.topics["/vision/cube_pose"].delay_s * 1e9)
    cube = {int(t): c for ep in gt.episodes
            for t, c in zip(ep.ticks_ns.tolist(), ep.zoh("/vision/cube_pose", lag_ns=-delay)[:, :3], strict=True)}
    d = spec2.feature_slices["panda_hand_to_vision_cube_pose"]
    for i, t in enumerate(stamps.tolist()):
        np.testing.assert_allclose(obs[i][d], cube[t] - truth[t][1], atol=1e-6)


def _arm_tf_bag(path: Path, steps: int = 60) -> tuple[Path, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """A bag whose only observation is tf, as an arm driver publishes it: world -> base static,
    base -> link1 and link1 -> hand moving, both in one TFMessage per tick (stamped 2 ms before it);
    a command and an unstamped success flag per tick. Returns the bag and, per tick, the hand's
    world position and rotation matrix composed by hand (written-out matrices, not scipy)."""
    from real_cell import quat_matrix

    def about(axis: int, angle: float) -> np.ndarray:
        q = np.zeros(4)
        q[axis], q[3] = math.sin(angle / 2), math.cos(angle / 2)
        return q

    p_wb, q_wb = np.array([1.0, 2.0, 0.0]), about(2, math.pi / 2)
    topics = {"/cmd": "sensor_msgs/msg/JointState", "/success": "std_msgs/msg/Bool",
              "/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage"}
    out = rb._BagOut(path, "mcap", topics)
    truth = {}
    records = [(rb.T0_NS - 1, "/tf_static", {"transforms": [rb._transform(rb.T0_NS - 1, "world", "base", p_wb, q_wb)]})]
    for k in range(steps + 1):
        tick = rb.T0_NS + rb.PERIOD_NS * (k + 1)
        p1, q1 = np.array([0.01 * k, 0.0, 0.3]), about(2, 0.02 * k)
        ph, qh = np.array([0.0, 0.2, 0.05 * math.sin(0.1 * k)]), about(0, 0.03 * k)
        stamp = tick - 2_000_000
        records.append((stamp + 1_000_000, "/tf", {"transforms": [rb._transform(stamp, "base", "link1", p1, q1),
                                                                  rb._transform(stamp, "link1", "hand", ph, qh)]}))
        r_wb, r1 = quat_matrix(q_wb), quat_matrix(q1)
        truth[tick] = (r_wb @ (r1 @ ph + p1) + p_wb, r_wb @ r1 @ quat_matrix(qh))
        if k < steps:
            records.append((tick + 4_000_000, "/cmd", {"header": rb._header(tick, ""), "name": ["dx", "dy"],
                                                       "position": [0.5 * math.sin(0.2 * k), 0.1], "velocity": [],
                                                       "effort": []}))
        records.append((tick + 3_000_000, "/success", {"data": False}))
    try:
        for log, topic, msg in sorted(records, key=lambda r: (r[0], r[1])):
            out.write(topic, log, msg)
    finally:
        out.close()
    return path, truth


def test_a_frame_with_children_is_not_drafted_and_a_two_link_chain_converts(tmp_path):
    """Only the leaf of the moving chain (hand, not link1) is looked up, from the root (world), over a
    static and two dynamic edges; the draft, unedited, converts to the hand pose composed by hand."""
    from real_cell import quat_matrix

    bag, truth = _arm_tf_bag(tmp_path / "arm.mcap")
    s = inspect_bags([bag])
    assert [(c.parent, c.child, c.dynamic) for c in s.guess.tf_chains] == [
        ("world", "hand", [("base", "link1"), ("link1", "hand")])]
    text = s.format()
    assert "\n  world -> base " in text and "\n    base -> link1 " in text and "\n      link1 -> hand " in text
    draft = tmp_path / "draft.yaml"
    draft.write_text(s.draft_spec())
    spec = load_task_spec(draft)
    assert [(f.name, f.tf) for f in spec.observation] == [("hand_pos", ("world", "hand")),
                                                         ("hand_quat", ("world", "hand"))]
    report = convert_bags([bag], draft, tmp_path / "arm.hdf5")
    assert report.kept >= 0.95 * 60, report.format()
    with h5py.File(tmp_path / "arm.hdf5") as f:
        stamps, obs = f["stamps_ns"][()], f["observations"][()]
    for i, t in enumerate(stamps.tolist()):
        pos, rot = truth[t]
        np.testing.assert_allclose(obs[i][:3], pos, atol=1e-6)
        np.testing.assert_allclose(quat_matrix(obs[i][3:7].astype(np.float64)), rot, atol=1e-6)


def _bag_without_signals(path: Path, episodes: list[bb.Episode]) -> Path:
    """A sim-style bag with no success / episode topic (its /task_state left out)."""
    types = {t: ty for t, ty in bb.TYPES.items() if t != "/task_state"}
    records = [r for r in bb.recording(episodes) if r.topic != "/task_state"]
    return bb.write_rosbags(path, records, types=types)


def test_draft_without_signal_topics(tmp_path):
    """No episode topic: one bag is one episode (split where the commands pause); no success-like
    topic: a placeholder with a comment, which the converter refuses (never converts garbage)."""
    eps = [bb.Episode(states=5, commands=4), bb.Episode(states=5, commands=4)]
    bag = _bag_without_signals(tmp_path / "one", eps)
    text = inspect_bags([bag]).draft_spec()
    spec = parse_task_spec(yaml.safe_load(text))
    assert spec.episode is None and spec.horizon == 4  # the reset pause splits the bag's 8 commands
    assert "the bag is one episode, split where the commands pause" in text
    assert spec.success.topic == PLACEHOLDER_TOPIC and "# PLACEHOLDER: no success-like topic" in text
    path = tmp_path / "draft.yaml"
    path.write_text(text)
    with pytest.raises(BagConversionError, match=r"needs topic\(s\) \['/REPLACE_ME/task_state'\]"):
        convert_bags([bag], path, tmp_path / "x.hdf5")
    assert not (tmp_path / "x.hdf5").exists()
    bags = [_bag_without_signals(tmp_path / f"ep{i}", eps[:1]) for i in range(2)]
    text = inspect_bags(bags).draft_spec()
    assert parse_task_spec(yaml.safe_load(text)).episode is None
    assert "# GUESS: no episode topic in the 2 bags: one bag is one episode" in text


def test_draft_uses_stamped_signals_when_the_bag_has_them(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "cell", episodes=3, seed=2, task_state=True)
    spec = parse_task_spec(yaml.safe_load(inspect_bags(gt.bags).draft_spec()))
    assert (spec.success.topic, spec.success.field, spec.success.name) == ("/task_state", "position[0]", "success")
    assert (spec.episode.topic, spec.episode.field, spec.episode.name) == ("/task_state", "position[1]", "episode")
    assert "/task_state" not in spec.observation_topics


def test_draft_of_a_sim_style_bag_reads_its_task_state(tmp_path):
    """The sim's convention (one stamped JointState of named signals) gives reward, success,
    episode and the other entries as signals, as config/lift.yaml has them."""
    bag = bb.write_rosbags(tmp_path / "sim", bb.standard_recording())
    s = inspect_bags([bag])
    spec = parse_task_spec(yaml.safe_load(s.draft_spec(name="tiny")))
    assert spec.name == "tiny" and spec.control_rate_hz == 10.0
    assert spec.reward.source == "topic" and spec.reward.signal.field == "position[0]"
    assert spec.success.field == "position[1]" and spec.episode.field == "position[2]"
    assert spec.command.topic == "/cmd" and spec.command.names == ("dx", "dy")
    assert {f.topic for f in spec.observation} == {"/eef", "/js"}


def test_cli_writes_table_json_and_draft(single, tmp_path, capsys):
    gt, s = single
    draft, js = tmp_path / "draft.yaml", tmp_path / "summary.json"
    assert main([str(gt.bags[0]), "--spec-out", str(draft), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.strip().startswith("/vision/cube_pose"))
    v = s.totals["/vision/cube_pose"]
    assert f"{v.latency_ms:.1f} / {v.latency_p95_ms:.1f}" in row and " 9.9" in row
    assert f"draft task spec: {draft}" in out
    load_task_spec(draft)
    data = json.loads(js.read_text())
    assert data["total"]["bags"] == 1 and data["guess"]["command"] == "/cmd"
    v = data["bags"][0]["topics"]["/vision/cube_pose"]
    assert abs(v["rate_hz"] - 10.0) < 0.2 and abs(v["latency_ms"] - 30.0) < 0.5
    assert data["bags"][0]["topics"]["/success"]["stamped"] is False


def test_command_override(single, tmp_path, capsys):
    gt, _s = single
    draft = tmp_path / "d.yaml"
    assert main([str(gt.bags[0]), "--command", "/joint_states", "--spec-out", str(draft)]) == 0
    spec = load_task_spec(draft)
    assert spec.command.topic == "/joint_states" and spec.act_dim == 9
    assert "/joint_states" not in spec.observation_topics and "/cmd" in spec.observation_topics
    capsys.readouterr()
    assert main([str(gt.bags[0]), "--command", "/nope", "--spec-out", str(draft)]) == 2
    err = capsys.readouterr().err
    assert "--command /nope: no such topic" in err and "/cmd" in err
    # an unstamped command part is fine now (placed at its receive time); a Bool is no command type
    assert main([str(gt.bags[0]), "--command", "/success", "--spec-out", str(draft)]) == 2
    assert "--command /success: std_msgs/msg/Bool is not a command type" in capsys.readouterr().err


def test_sqlite3_bag(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "db", episodes=2, seed=4, storage="sqlite3")
    s = inspect_bags(gt.bags)
    assert s.bags[0].storage == "sqlite3" and s.totals["/cmd"].count == sum(e.steps for e in gt.episodes)
    assert abs(s.totals["/vision/cube_pose"].latency_ms - 30.0) < 1.0


def _empty_mcap(path: Path) -> Path:
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        Writer(f).finish()
    return path


def _empty_rosbag2(path: Path) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        w.add_connection("/x", "std_msgs/msg/Bool", typestore=bb.TS)
    return path


@pytest.mark.parametrize("case, needle", [
    ("missing", "no such file or directory -> give a rosbag2 directory"),
    ("not_a_bag", "not a bag (expected a rosbag2 directory"),
    ("garbage_mcap", "not an MCAP file (bad magic"),  # not a truncated one: --salvage cannot help
    ("random_mcap", "not an MCAP file (bad magic"),
    ("empty_mcap", "the bag is empty (no messages) -> record some data"),
    ("empty_rosbag2", "the bag is empty (no messages) -> record some data"),
    ("empty_dir", "no bag found"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, case, needle):
    path = tmp_path / case
    if case == "not_a_bag":
        path = tmp_path / "notes.txt"
        path.write_text("hello")
    elif case == "garbage_mcap":
        path = tmp_path / "x.mcap"
        path.write_bytes(b"\x00" * 100)
    elif case == "random_mcap":
        path = tmp_path / "x.mcap"
        path.write_bytes(np.random.default_rng(8).bytes(5000))
    elif case == "empty_mcap":
        path = _empty_mcap(tmp_path / "e.mcap")
    elif case == "empty_rosbag2":
        path = _empty_rosbag2(path)
    elif case == "empty_dir":
        path.mkdir()
    assert main([str(path)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err
    assert err.startswith("fdq-inspect: error: ") and str(path) in err and needle in err


def test_truncated_bag_needs_salvage(single, tmp_path, capsys):
    gt, s = single
    cut = tmp_path / "cut.mcap"
    data = gt.bags[0].read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main([str(cut)]) == 2
    assert "truncated" in capsys.readouterr().err
    assert main([str(cut), "--salvage"]) == 0
    salvaged = inspect_bags([cut], salvage=True)
    assert 0 < salvaged.totals["/cmd"].count < s.totals["/cmd"].count
    assert abs(salvaged.totals["/vision/cube_pose"].latency_ms - 30.0) < 1.0


def test_unwritable_output_exits_2(single, tmp_path, capsys):
    gt, _s = single
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main([str(gt.bags[0]), "--json", str(blocker / "sub" / "s.json")]) == 2
    err = capsys.readouterr().err
    assert "cannot write" in err and len(err.strip().splitlines()) == 1


def test_entry_point_registered():
    setup = (Path(__file__).resolve().parents[2] / "setup.py").read_text()
    assert '"fdq-inspect = fdq_ros.convert.inspect:main"' in setup


def test_stamps_on_another_clock_are_one_note_not_one_per_topic(tmp_path):
    """A healthy bag stamped in sim time (receive times are wall time) warned once per topic that its
    clocks differ; now one note names every such topic (and says /clock, if recorded, explains it)."""
    from dataclasses import replace

    offset = 1_700_000_000 * 10**9  # the receive clock runs 54 years ahead of the stamps
    records = [replace(r, log=r.log + offset) for r in bb.standard_recording()]
    bag = bb.write_rosbags(tmp_path / "simtime", records)
    notes = inspect_bags([bag]).notes
    clock_notes = [n for n in notes if "different clocks" in n]
    assert len(clock_notes) == 1, notes
    assert all(t in clock_notes[0] for t in ("/eef", "/js")), clock_notes
    assert "sim time, or an unsynchronised machine" in clock_notes[0]
