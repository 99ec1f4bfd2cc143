"""The real-cell bag fixture (test/robot_bags.py) proven by reading it back two independent ways:
rosbags' AnyReader and the mcap + mcap_ros2 reader. Topics, types, rates, the vision topic's 30 ms
log delay and 3% drops, unstamped signals, the stop-at-success logger and the ground truth's
consistency with what was written."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import robot_bags as rb
from rosbags.highlevel import AnyReader

from fdq_ros.convert.sources import resolve_bags


def read_any(paths: list[Path]) -> dict[str, dict]:
    """topic -> {'type', 'log': [...], 'stamp': [...] or None, 'msgs': [...]} with AnyReader,
    every message deserialised."""
    out: dict[str, dict] = {}
    with AnyReader(list(paths)) as reader:
        for conn, log, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            entry = out.setdefault(conn.topic, {"type": conn.msgtype, "log": [], "stamp": [], "msgs": []})
            entry["log"].append(log)
            header = getattr(msg, "header", None)
            entry["stamp"].append(None if header is None else header.stamp.sec * 10**9 + header.stamp.nanosec)
            entry["msgs"].append(msg)
    return out


def read_mcap(path: Path) -> dict[str, list]:
    """topic -> [(log time, schema name, decoded msg)] with mcap + mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out[channel.topic].append((message.log_time, schema.name, decoded))
    return dict(out)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """One bag, 9 episodes (6 successes), with tf."""
    gt = rb.write_robot_bag(tmp_path_factory.mktemp("rb") / "cell", episodes=9, seed=3, tf=True)
    return gt, read_any(gt.bags)


def _periods(entry: dict, key: str = "stamp") -> np.ndarray:
    return np.diff(np.sort(np.asarray(entry[key], dtype=np.int64)))


def test_topics_types_and_counts(single):
    gt, got = single
    assert {t: e["type"] for t, e in got.items()} == {**rb.TOPICS, **rb.TF_TOPICS}
    for topic in got:
        assert len(got[topic]["msgs"]) == gt.count(topic), topic
    assert len(got["/tf_static"]["msgs"]) == 1
    assert [m.data for m in got["/episode"]["msgs"]] == list(range(9))
    assert gt.successes == [True, True, False] * 3


def test_every_message_decodes_with_the_independent_mcap_reader(single):
    gt, got = single
    mc = read_mcap(gt.bags[0])
    assert {t: len(v) for t, v in mc.items()} == {t: len(e["msgs"]) for t, e in got.items()}
    assert {t: v[0][1] for t, v in mc.items()} == {**rb.TOPICS, **rb.TF_TOPICS}
    js = mc["/joint_states"][0][2]
    assert list(js.name) == rb.JOINT_NAMES and len(js.position) == 9 and len(js.velocity) == 9
    cmd = mc["/cmd"][0][2]
    assert list(cmd.name) == rb.COMMAND_NAMES and len(cmd.position) == 7
    # the values written are the truth's (same log-time order in both readers)
    written = [m for m in sorted(gt.messages("/eef_pose"), key=lambda m: m.log_ns)]
    for (_log, _s, msg), m in zip(mc["/eef_pose"], written, strict=True):
        p = msg.pose.position
        assert np.allclose([p.x, p.y, p.z], m.values[:3])


def test_rates_20_and_10_hz(single):
    _gt, got = single
    for topic in ("/joint_states", "/eef_pose", "/cmd"):
        period = np.median(_periods(got[topic]))
        assert abs(period - 50e6) < 1e6, (topic, period)
    assert got["/tf"]["stamp"][0] is None  # TFMessage: the stamps are inside, per transform
    assert abs(np.median(_periods(got["/tf"], "log")) - 50e6) < 1e6
    assert abs(np.median(_periods(got["/vision/cube_pose"])) - 100e6) < 2e6
    assert abs(np.median(_periods(got["/success"], "log")) - 50e6) < 1e6  # unstamped: by log time


def test_stamp_jitter_and_transport_delay(single):
    gt, got = single
    ticks = np.concatenate([e.ticks_ns for e in gt.episodes])
    stamps = np.asarray(got["/joint_states"]["stamp"])
    nearest = ticks[np.abs(stamps[:, None] - ticks[None, :]).argmin(axis=1)]
    offset = (stamps - nearest) / 1e6
    assert 1.5 < offset.std() < 2.5 and abs(offset.mean()) < 0.5 and np.abs(offset).max() <= 6.0
    delay = (np.asarray(got["/joint_states"]["log"]) - stamps) / 1e6
    assert 1.0 <= delay.min() and delay.max() < 3.0
    cmd = got["/cmd"]
    assert set(cmd["stamp"]) <= set(ticks.tolist())  # commands are stamped exactly at the tick
    assert 4.0 <= min((np.asarray(cmd["log"]) - np.asarray(cmd["stamp"])) / 1e6) < 8.0


def test_vision_is_logged_30_ms_late_and_drops_3_percent(single):
    gt, got = single
    v = got["/vision/cube_pose"]
    latency = (np.asarray(v["log"]) - np.asarray(v["stamp"])) / 1e6
    assert abs(np.median(latency) - 30.0) < 0.5 and latency.min() >= 27.0 and latency.max() <= 33.0
    dropped = len(gt.dropped("/vision/cube_pose"))
    written = len(v["msgs"])
    assert dropped == round(0.03 * (dropped + written)) and dropped >= 3
    # each drop (that is not at an episode's edge) shows as a ~200 ms hole between stamps
    holes = sum(int(round(p / 100e6)) - 1 for p in _periods(v) if 150e6 < p < 1e9)
    inner = [s for e in gt.episodes for s in e.dropped.get("/vision/cube_pose", [])
             if e.ticks_ns[0] + 100e6 < s < e.ticks_ns[e.last_observed_tick] - 100e6]
    assert holes >= len(inner) and holes <= dropped
    # a capture is the cube as it was at its stamp
    m = gt.messages("/vision/cube_pose")[5]
    e = gt.episodes[m.episode]
    s = rb._state_at(e.states, list(e.actions), e.ticks_ns, m.stamp_ns)
    assert np.allclose(m.values[:3], s.cube)


def test_unstamped_success_and_episode(single):
    gt, got = single
    assert got["/success"]["stamp"][0] is None and got["/episode"]["stamp"][0] is None
    success = got["/success"]
    logs, flags = np.asarray(success["log"]), [m.data for m in success["msgs"]]
    assert sum(flags) == sum(gt.successes)
    starts = got["/episode"]["log"]
    for e, start in zip(gt.episodes, starts, strict=True):
        assert start == e.ticks_ns[0] - rb.EPISODE_LEAD_NS
        mine = [f for t, f in zip(logs, flags, strict=True) if e.ticks_ns[0] <= t <= e.ticks_ns[-1] + 10e6]
        assert len(mine) == len(e.ticks_ns)  # one per tick
        assert mine[-1] == e.success and not any(mine[:-1])


def test_logger_stops_observations_at_the_success_step(single):
    gt, got = single
    js = np.asarray(got["/joint_states"]["stamp"])
    for e in gt.episodes:
        window = js[(js > e.ticks_ns[0] - 10e6) & (js < e.ticks_ns[-1] + 10e6)]
        if e.success:
            k = e.success_step
            assert e.steps == k and len(e.ticks_ns) == k + 1
            assert len(window) == k and window.max() < e.ticks_ns[k] - 40e6  # nothing at tick K
            assert e.truth("/vision/cube_pose")[k, 2] > rb.SUCCESS_Z  # the cube is up at K
        else:
            assert e.steps == 80 and len(window) == 81  # the state after the last command is there
            assert np.allclose(e.truth("/vision/cube_pose")[:, 2], rb.CUBE_Z0)  # never moved


def test_ground_truth_zoh_matches_the_messages(single):
    gt, got = single
    e = gt.episodes[0]
    # with a look-ahead past the jitter, the hold picks the message of each tick itself
    held = e.zoh("/joint_states", lag_ns=7_000_000)
    assert not np.isnan(held[: e.last_observed_tick + 1]).any()
    ep_msgs = e.messages["/joint_states"]
    assert np.allclose(held[: len(ep_msgs)], np.array([m.values for m in ep_msgs]))
    # which differs from the exact value at the tick by at most speed x jitter
    exact = e.truth("/joint_states")[: len(ep_msgs)]
    assert np.abs(held[: len(ep_msgs)] - exact)[:, :9].max() < 0.02
    # at-or-before without look-ahead: about half the ticks hold the previous message
    age = e.age_ns("/joint_states")[1: len(ep_msgs)]
    assert 0.2 < np.mean(age > 25e6) < 0.8
    # the vision hold is up to a capture period (+ drops) old
    vage = e.age_ns("/vision/cube_pose")
    assert vage[vage >= 0].max() > 50e6
    # commands: exact at the ticks
    assert np.array_equal(e.zoh("/cmd")[: e.steps], e.actions)
    assert np.all(np.abs(e.actions) <= 1.0)
    assert e.truth("/success")[:, 0].tolist() == [0.0] * e.success_step + [1.0]


def test_one_bag_per_episode_folder(tmp_path):
    gt = rb.write_robot_bag(tmp_path / "eps", episodes=3, seed=1, layout="per_episode")
    assert [p.name for p in gt.bags] == ["episode_000.mcap", "episode_001.mcap", "episode_002.mcap"]
    assert [b.path for b in resolve_bags([tmp_path / "eps"])] == gt.bags
    for bag, e in zip(gt.bags, gt.episodes, strict=True):
        got = read_any([bag])
        assert len(got["/episode"]["msgs"]) == 1 and got["/episode"]["msgs"][0].data == e.episode_id
        assert len(got["/cmd"]["msgs"]) == e.steps
        assert "/tf" not in got


def test_sqlite3_storage_reads_the_same(tmp_path):
    a = rb.write_robot_bag(tmp_path / "m", episodes=2, seed=5)
    b = rb.write_robot_bag(tmp_path / "s", episodes=2, seed=5, storage="sqlite3")
    assert (b.bags[0] / "metadata.yaml").exists()
    ga, gb = read_any(a.bags), read_any(b.bags)
    assert {t: e["type"] for t, e in ga.items()} == {t: e["type"] for t, e in gb.items()}
    for topic in ga:
        assert ga[topic]["log"] == gb[topic]["log"] and ga[topic]["stamp"] == gb[topic]["stamp"]
    x = [m.position.tolist() for m in ga["/joint_states"]["msgs"]]
    y = [m.position.tolist() for m in gb["/joint_states"]["msgs"]]
    assert x == y


def test_deterministic_per_seed(tmp_path):
    a = rb.write_robot_bag(tmp_path / "a", episodes=2, seed=7)
    b = rb.write_robot_bag(tmp_path / "b", episodes=2, seed=7)
    c = rb.write_robot_bag(tmp_path / "c", episodes=2, seed=8)
    assert a.bags[0].read_bytes() == b.bags[0].read_bytes()
    assert a.bags[0].read_bytes() != c.bags[0].read_bytes()


def test_task_state_variant_adds_a_stamped_signal_topic_only(tmp_path):
    plain = rb.write_robot_bag(tmp_path / "p", episodes=3, seed=9)
    ts = rb.write_robot_bag(tmp_path / "t", episodes=3, seed=9, task_state=True)
    a, b = read_any(plain.bags), read_any(ts.bags)
    assert set(b) - set(a) == {"/task_state"} and b["/task_state"]["type"] == "sensor_msgs/msg/JointState"
    for topic in a:  # the rest of the recording is unchanged
        assert a[topic]["log"] == b[topic]["log"] and a[topic]["stamp"] == b[topic]["stamp"]
    st = b["/task_state"]
    assert st["log"] == b["/success"]["log"]  # published with /success, but stamped at the tick
    ticks = set(np.concatenate([e.ticks_ns for e in ts.episodes]).tolist())
    assert set(st["stamp"]) == ticks
    assert [list(m.name) for m in st["msgs"][:1]] == [rb.TASK_STATE_NAMES]
    success = [m.position[0] for m in st["msgs"]]
    assert success == [float(m.data) for m in b["/success"]["msgs"]]
    assert sorted({m.position[1] for m in st["msgs"]}) == [0.0, 1.0, 2.0]
