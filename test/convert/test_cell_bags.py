"""The cell-shaped folder of per-episode bags (test/cell_bags.py, issue 37): 100 Hz joint states, the
end effector only in /tf, a 15 Hz tracker logged 40 ms late with 5% drops, a TwistStamped arm plus
an unstamped Float64 gripper, a Bool success published once. First the writer proven by reading its
bags back (rosbags' AnyReader, and mcap + mcap_ros2 for MCAP, sqlite3 itself for rosbag2 sqlite3); then the converter (the multi-part
command, the lying-stamp rule) and fdq-inspect's draft checked against its exact truth."""

from __future__ import annotations

from pathlib import Path

import cell_bags as cb
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

ROOT = Path(__file__).resolve().parents[2]


def read_bag(path: Path) -> dict[str, dict]:
    """topic -> {'type', 'log', 'stamp' (None: no header; /tf: the transform's), 'msgs'} (AnyReader)."""
    out: dict[str, dict] = {}
    with AnyReader([path]) as reader:
        for conn in reader.connections:
            out[conn.topic] = {"type": conn.msgtype, "log": [], "stamp": [], "msgs": []}
        for conn, log, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            entry = out[conn.topic]
            entry["log"].append(log)
            header = msg.transforms[0].header if conn.msgtype == "tf2_msgs/msg/TFMessage" else getattr(msg, "header", None)
            entry["stamp"].append(None if header is None else header.stamp.sec * 10**9 + header.stamp.nanosec)
            entry["msgs"].append(msg)
    return out


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def cell(request, tmp_path_factory):
    """10 episodes (7 successes), 2 lying tracker stamps per bag, read back bag by bag."""
    gt = cb.write_cell_bags(tmp_path_factory.mktemp("cell") / "bags", episodes=10, seed=3,
                            storage=request.param, lying_stamps=2)
    return gt, [read_bag(b) for b in gt.bags]


# -- (a) the writer ------------------------------------------------------------------------------


def test_one_bag_per_episode_every_topic_in_every_bag(cell):
    gt, read = cell
    assert len(gt.bags) == len(gt.episodes) == 10 and gt.successes == [True, True, False] * 3 + [True]
    assert sorted(p.name for p in gt.folder.iterdir()) == [b.name for b in gt.bags]
    for ep, bag in zip(gt.episodes, read, strict=True):
        assert {t: e["type"] for t, e in bag.items()} == cb.TOPICS  # /task/done listed even when empty
        for topic in cb.TOPICS:
            assert len(bag[topic]["msgs"]) == (1 if topic == cb.TF_STATIC else len(ep.messages[topic])), topic
        # /tf_static first: world -> base_link, identity rotation, at the bag's start
        first = min(log for e in bag.values() for log in e["log"])
        assert bag[cb.TF_STATIC]["log"] == [first] == [ep.start_ns]
        (tr,) = bag[cb.TF_STATIC]["msgs"][0].transforms
        assert (tr.header.frame_id, tr.child_frame_id) == ("world", "base_link")
        assert [tr.transform.rotation.x, tr.transform.rotation.y, tr.transform.rotation.z,
                tr.transform.rotation.w] == [0.0, 0.0, 0.0, 1.0]
        assert max(log for e in bag.values() for log in e["log"]) < ep.end_ns
        # success: one True at the success tick (logged 3-5 ms after it); a failure: nothing
        done = bag[cb.DONE]
        if ep.success:
            assert [m.data for m in done["msgs"]] == [True]
            assert 3_000_000 <= done["log"][0] - ep.ticks_ns[ep.success_step] < 5_000_000
        else:
            assert done["msgs"] == [] and ep.steps == 80
        assert len(ep.ticks_ns) == ep.steps + 1


def test_joint_states_and_tf_at_100_hz_on_the_drivers_clock(cell):
    gt, read = cell
    for ep, bag in zip(gt.episodes, read, strict=True):
        js, tf = bag[cb.JOINT_STATES], bag[cb.TF]
        stamps = np.array(js["stamp"])
        periods = np.diff(stamps)
        assert abs(np.median(periods) - 10e6) < 0.5e6 and periods.min() > 7e6 and periods.max() < 13e6
        # stamps on one 10 ms clock for the whole folder, 1 ms jitter at most
        phase = (stamps - stamps[0]) % 10_000_000
        assert np.all(np.minimum(phase, 10_000_000 - phase) <= 2_000_000)
        latency = np.array(js["log"]) - stamps
        assert latency.min() >= 1_000_000 and latency.max() < 2_000_000
        # duration: from the recorder's start to its stop, the arm at rest before and after
        assert stamps[0] - ep.start_ns < 12_000_000 and ep.end_ns - stamps[-1] < 12_000_000
        assert abs(len(stamps) - (ep.end_ns - ep.start_ns) / 10e6) <= 1
        m = js["msgs"][0]
        assert list(m.name) == cb.JOINT_NAMES and len(m.position) == len(m.velocity) == len(m.effort) == 9
        # tf: one base_link -> tool0 per joint state, with its stamp, logged a little later
        assert tf["stamp"] == js["stamp"]
        assert all(len(t.transforms) == 1 and (t.transforms[0].header.frame_id, t.transforms[0].child_frame_id)
                   == ("base_link", "tool0") for t in tf["msgs"])
        lat = np.array(tf["log"]) - np.array(tf["stamp"])
        assert lat.min() >= 1_200_000 and lat.max() < 2_200_000


def test_the_tracker_is_15_hz_40_ms_late_and_drops_5_percent(cell):
    gt, read = cell
    honest = [(s, log) for e in gt.episodes for m in e.messages[cb.TRACKER] if not m.lying
              for s, log in [(m.stamp_ns, m.log_ns)]]
    latency = np.array([log - s for s, log in honest])
    assert 39_000_000 <= latency.min() and latency.max() <= 41_000_000
    assert abs(np.median(latency) - 40e6) < 0.3e6
    captures = sum(len(e.messages[cb.TRACKER]) + len(e.dropped[cb.TRACKER]) for e in gt.episodes)
    assert len(gt.dropped(cb.TRACKER)) == round(0.05 * captures)
    assert sum(len(bag[cb.TRACKER]["msgs"]) for bag in read) == captures - round(0.05 * captures)
    # 15 Hz on one clock phase for the folder: every capture (kept or dropped) is on the grid
    every = np.sort(np.array([m.capture_ns for e in gt.episodes for m in e.messages[cb.TRACKER]]
                             + gt.dropped(cb.TRACKER), dtype=np.int64))
    grid = 1e9 / 15
    k = np.round((every - every[0]) / grid)
    assert np.abs(every - every[0] - k * grid).max() < 2e6  # 0.9 ms capture jitter each
    per_bag = [np.diff(np.sort([m.capture_ns for m in e.messages[cb.TRACKER]] + e.dropped[cb.TRACKER]))
               for e in gt.episodes]
    assert all(abs(np.median(p) - grid) < 1e6 for p in per_bag)
    assert all(m.header.frame_id == "world" for bag in read for m in bag[cb.TRACKER]["msgs"])


def test_the_commands_arm_stamped_at_the_tick_gripper_unstamped_just_after(cell):
    gt, read = cell
    for ep, bag in zip(gt.episodes, read, strict=True):
        ticks = ep.ticks_ns[: ep.steps]
        arm, grip = bag[cb.ARM], bag[cb.GRIPPER]
        assert np.array_equal(arm["stamp"], ticks) and np.all(np.diff(ticks) == 50_000_000)
        lat = np.array(arm["log"]) - ticks
        assert lat.min() >= 4_000_000 and lat.max() < 7_000_000
        assert grip["stamp"] == [None] * ep.steps
        glat = np.array(sorted(grip["log"])) - ticks
        assert glat.min() >= 5_000_000 and glat.max() < 8_000_000  # within tolerance_s of the arm's stamp
        got = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z, m.twist.angular.x,
                         m.twist.angular.y, m.twist.angular.z] for m in arm["msgs"]])
        gripper = np.array([m.data for m in grip["msgs"]])
        assert np.array_equal(np.column_stack([got, gripper]), ep.actions)
        assert all(m.header.frame_id == "base_link" for m in arm["msgs"])
    acts = np.concatenate([e.actions for e in gt.episodes])
    assert np.array_equal(np.round(acts / cb.QUANTUM) * cb.QUANTUM, acts)  # multiples of 2**-20
    assert np.array_equal(acts.astype(np.float32).astype(np.float64), acts)  # float32 holds them
    assert np.abs(acts).max() <= 1.0 and set(np.unique(acts[:, 6])) <= {-1.0, 1.0}


def test_the_values_written_are_the_truths(cell):
    gt, read = cell
    for ep, bag in zip(gt.episodes, read, strict=True):
        for m, msg in zip(ep.messages[cb.JOINT_STATES], bag[cb.JOINT_STATES]["msgs"], strict=True):
            assert np.array_equal(np.concatenate([msg.position, msg.velocity, msg.effort]), m.values)
        for m, msg in zip(ep.messages[cb.TF], bag[cb.TF]["msgs"], strict=True):
            t = msg.transforms[0].transform
            assert np.array_equal([t.translation.x, t.translation.y, t.translation.z, t.rotation.x,
                                   t.rotation.y, t.rotation.z, t.rotation.w], m.values)
        for m, msg in zip(ep.messages[cb.TRACKER], bag[cb.TRACKER]["msgs"], strict=True):
            p, q = msg.pose.position, msg.pose.orientation
            assert np.array_equal([p.x, p.y, p.z, q.x, q.y, q.z, q.w], m.values)
        # the truth's messages are the sensors sampled at their capture instant: on the ticks the
        # joint states held there differ from the exact state by under 10 ms of motion
        truth = ep.truth(cb.JOINT_STATES)[:, :9]
        held = ep.held(cb.JOINT_STATES, cb.FIELDS[cb.JOINT_STATES][:9], cb.Timing(max_age_ns=12_000_000))
        assert np.isfinite(held).all() and np.abs(held - truth).max() < 0.02


def test_lying_stamps_are_marked_and_off_by_one_second(cell):
    gt, read = cell
    for ep, bag in zip(gt.episodes, read, strict=True):
        liars = ep.lying(cb.TRACKER)
        assert len(liars) == 2
        assert [m.stamp_ns - m.capture_ns for m in liars] == [1_000_000_000, -1_000_000_000]
        assert all(ep.ticks_ns[0] <= m.log_ns <= ep.ticks_ns[-1] for m in liars)
        index = [ep.messages[cb.TRACKER].index(m) for m in liars]
        assert index[1] - index[0] > 1 and index[0] >= 5
        written = dict(zip(bag[cb.TRACKER]["log"], bag[cb.TRACKER]["stamp"], strict=True))
        assert [written[m.log_ns] for m in liars] == [m.stamp_ns for m in liars]
        assert not ep.lying(cb.JOINT_STATES)


def test_the_bags_read_the_same_with_an_independent_reader(cell):
    """MCAP: mcap + mcap_ros2 decode every message; sqlite3: the rosbag2 tables read with sqlite3."""
    gt, read = cell
    for path, bag in zip(gt.bags, read, strict=True):
        if gt.storage == "mcap":
            from mcap.reader import make_reader
            from mcap_ros2.decoder import DecoderFactory

            counts: dict[str, int] = {}
            with path.open("rb") as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                channels = {c.topic for c in reader.get_summary().channels.values()}
                for _schema, channel, _message, _decoded in reader.iter_decoded_messages():
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
        else:
            import sqlite3

            (db,) = path.glob("*.db3")
            with sqlite3.connect(db) as con:
                channels = {t for (t,) in con.execute("SELECT name FROM topics")}
                counts = dict(con.execute("SELECT t.name, COUNT(*) FROM messages m JOIN topics t "
                                          "ON m.topic_id = t.id GROUP BY t.name"))
        assert channels == set(cb.TOPICS)
        assert counts == {t: len(e["msgs"]) for t, e in bag.items() if e["msgs"]}


def test_the_tool0_pose_in_world_composes_to_the_truth_bit_for_bit(tmp_path):
    """The world -> tool0 pose the truth gives equals what scipy composes from the two edges (as
    fdq_ros/spec/tf.py does: identity, then each edge's rotation and translation)."""
    from scipy.spatial.transform import Rotation

    gt = cb.write_cell_bags(tmp_path / "bags", episodes=2, seed=4)
    ep = gt.episodes[0]
    timing = cb.Timing(max_age_ns=25_000_000)
    edge, world = ep.tf_pose("base_link", "tool0", timing), ep.tf_pose("world", "tool0", timing)
    static = Rotation.from_quat([0.0, 0.0, 0.0, 1.0])
    for e, w in zip(edge, world, strict=True):
        r = Rotation.from_quat(e[3:])
        pos = np.zeros(3) + Rotation.identity().apply(cb.BASE_POS) + (Rotation.identity() * static).apply(e[:3])
        quat = (Rotation.identity() * static * r).as_quat()
        assert np.array_equal(np.concatenate([pos, quat]), w)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_deterministic_bytes_per_seed_and_lying_stamps_change_only_the_liars(tmp_path, storage):
    a = cb.write_cell_bags(tmp_path / "a", episodes=3, seed=7, storage=storage)
    b = cb.write_cell_bags(tmp_path / "b", episodes=3, seed=7, storage=storage)
    c = cb.write_cell_bags(tmp_path / "c", episodes=3, seed=8, storage=storage)

    def content(gt):
        files = [f for bag in gt.bags for f in ([bag] if bag.is_file() else sorted(bag.iterdir()))]
        return [(f.name, f.read_bytes()) for f in files]

    assert content(a) == content(b) and content(a) != content(c)
    liar = cb.write_cell_bags(tmp_path / "l", episodes=3, seed=7, storage=storage, lying_stamps=3,
                              lying_topic=cb.JOINT_STATES)
    for e, f in zip(a.episodes, liar.episodes, strict=True):
        assert np.array_equal(e.actions, f.actions)
        for topic, ms in e.messages.items():
            got = f.messages[topic]
            assert [(m.log_ns, m.capture_ns) for m in ms] == [(m.log_ns, m.capture_ns) for m in got]
            changed = [i for i, (m, n) in enumerate(zip(ms, got, strict=True)) if m.stamp_ns != n.stamp_ns]
            assert changed == [i for i, n in enumerate(got) if n.lying]
            assert len(changed) == (3 if topic == cb.JOINT_STATES else 0)


def test_a_ten_episode_folder_is_small_and_written_in_seconds(tmp_path):
    import time

    start = time.perf_counter()
    gt = cb.write_cell_bags(tmp_path / "ten", episodes=10, seed=0, storage="sqlite3")
    seconds = time.perf_counter() - start
    size = sum(f.stat().st_size for f in gt.folder.rglob("*") if f.is_file())
    messages = sum(gt.count(t) for t in cb.TOPICS)
    assert 5_000 < messages < 20_000 and size < 4_000_000, (messages, size)
    assert seconds < 30, seconds  # a few seconds on a laptop; generous for a loaded CI host


# -- (b) the converter: the multi-part command, the hold rule, lying stamps -----------------------


def read_h5(path: Path) -> dict[str, np.ndarray]:
    import h5py

    with h5py.File(path) as f:
        return {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset)}


def predicted_steps(gt: cb.CellTruth, expected: dict[int, np.ndarray]) -> set[int]:
    """The ticks whose transition the hold rule can make: an observation at the step and one at the
    next tick (every block held, fresh enough)."""
    out = set()
    for e in gt.episodes:
        ok = np.isfinite(expected[e.index]).all(axis=1)
        out |= {int(e.ticks_ns[k]) for k in range(e.steps) if ok[k] and ok[k + 1]}
    return out


def check_against_truth(gt: cb.CellTruth, spec, data: dict, lying_placed: str = "drop") -> set[int]:
    """Every converted transition equals the truth at its tick: observation and next observation the
    held frames (float32 of the float64 written), the 7 action axes exact, reward / terminal from the
    one success message, a timeout at a failure's horizon. Returns the converted ticks."""
    by_tick = gt.by_tick
    expected = {e.index: e.expected(spec, lying_placed) for e in gt.episodes}
    stamps = data["stamps_ns"].tolist()
    assert len(set(stamps)) == len(stamps)
    for i, stamp in enumerate(stamps):
        ep, k = by_tick[stamp]
        exp = expected[ep.index]
        assert k < ep.steps
        np.testing.assert_array_equal(data["observations"][i], exp[k].astype(np.float32), err_msg=f"tick {k}")
        np.testing.assert_array_equal(data["next_observations"][i], exp[k + 1].astype(np.float32))
        np.testing.assert_array_equal(data["actions"][i], ep.actions[k].astype(np.float32))
        terminal = ep.success and k == ep.success_step - 1
        assert bool(data["terminals"][i]) == terminal and data["rewards"][i] == float(terminal), (ep.index, k)
        if not ep.success and k == ep.steps - 1:
            assert bool(data["timeouts"][i])
    got = set(stamps)
    assert got <= predicted_steps(gt, expected)
    return got


def _convert(gt: cb.CellTruth, spec, out: Path):
    from fdq_ros.convert.converter import convert_bags

    report = convert_bags(gt.bags, spec, out)
    return report, read_h5(out)


def _check_figures(gt: cb.CellTruth, spec, report, data, lying_placed: str = "drop") -> set[int]:
    got = check_against_truth(gt, spec, data, lying_placed)
    assert report.kept == len(got) >= 0.95 * gt.steps, report.format()
    assert int(data["terminals"].sum()) == sum(gt.successes) == report.successes == report.terminals
    assert len(set(data["episode_ids"].tolist())) == report.episodes == len(gt.episodes)
    return got


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_cell_converts_by_its_hand_written_spec_equal_to_the_truth(tmp_path, storage):
    gt = cb.write_cell_bags(tmp_path / "bags", episodes=10, seed=11, storage=storage)
    spec = cb.cell_spec()
    assert spec.command.axis_names == cb.ACTION_NAMES
    report, data = _convert(gt, spec, tmp_path / "cell.hdf5")
    got = _check_figures(gt, spec, report, data)
    # every step the hold rule can make is made (nothing dropped for the pairing of the two parts)
    expected = {e.index: e.expected(spec) for e in gt.episodes}
    assert got == predicted_steps(gt, expected)
    assert not any(b.lying_stamps for b in report.bags)
    # the 15 Hz tracker feeding a 20 Hz controller: the previous frame held at about 1 step in 4
    sync = {k: v for b in report.bags for k, v in b.sync.items() if k == cb.TRACKER}
    assert sync and all(v["age_ms_max"] <= 250 for v in sync.values())


@pytest.mark.parametrize("lying_topic", [cb.TRACKER, cb.JOINT_STATES])
def test_lying_stamps_are_counted_and_no_step_uses_a_lying_frame(tmp_path, lying_topic):
    gt = cb.write_cell_bags(tmp_path / "bags", episodes=10, seed=12, storage="mcap", lying_stamps=3,
                            lying_topic=lying_topic)
    spec = cb.cell_spec()
    report, data = _convert(gt, spec, tmp_path / "lying.hdf5")
    got = _check_figures(gt, spec, report, data)  # the truth drops the liars, as the converter must
    assert [b.lying_stamps for b in report.bags] == [{lying_topic: 3}] * len(gt.bags)
    # The liars mattered: placed at their receive time some kept steps would hold one (with values
    # other than the frame the converter held); trusting a tracker's stamps changes some steps too (a
    # joint state 1 s off lands next to an honest sample of the 100 Hz clock: rarely the latest).
    timing = cb.Timing.of(spec, lying_topic)
    would_hold = 0
    for e in gt.episodes:
        idx = e.held_index(lying_topic, timing, lying_placed="log")
        would_hold += sum(1 for k, t in enumerate(e.ticks_ns.tolist())
                          if t in got and idx[k] >= 0 and e.messages[lying_topic][idx[k]].lying)
    assert would_hold > 0
    differs = {placed: sum(int(not np.array_equal(e.expected(spec, placed)[k], e.expected(spec)[k], equal_nan=True))
                           for e in gt.episodes for k, t in enumerate(e.ticks_ns.tolist()) if t in got)
               for placed in ("stamp", "log")}
    assert differs["log"] > 0 and (differs["stamp"] > 0 or lying_topic == cb.JOINT_STATES), differs


# -- (c) fdq-inspect's draft of the cell converts as written ---------------------------------------



@pytest.mark.parametrize(("storage", "commands", "lying"), [("mcap", False, 0), ("sqlite3", True, 0),
                                                            ("mcap", True, 2), ("sqlite3", False, 2)])
def test_fdq_inspects_draft_converts_with_the_same_figures(tmp_path, capsys, storage, commands, lying):
    """The draft, unedited, or with the command topics named on the command line (one per part, in
    action order), converts the cell folder as the hand-written spec does."""
    from fdq_ros.convert.inspect import main
    from fdq_ros.spec.task_spec import load_task_spec

    gt = cb.write_cell_bags(tmp_path / "bags", episodes=10, seed=13, storage=storage, lying_stamps=lying)
    draft = tmp_path / "draft.yaml"
    argv = [str(gt.folder), "--spec-out", str(draft)] + (["--command", cb.ARM, "--command", cb.GRIPPER] if commands else [])
    assert main(argv) == 0, capsys.readouterr().err
    first = draft.read_text().splitlines()[0]  # the sources said in a line, not one path per episode
    assert first.startswith(f"# DRAFT task spec written by fdq-inspect from {len(gt.bags)} bags (") and len(first) < 400
    spec = load_task_spec(draft)
    assert [p.topic for p in spec.command.parts] == [cb.ARM, cb.GRIPPER] and spec.command.step_part == 0
    assert spec.command.axis_names == cb.ACTION_NAMES
    assert spec.episode is None and spec.success.topic == cb.DONE
    assert {f.tf for f in spec.observation if f.kind == "tf"} == {("world", "tool0")}
    report, data = _convert(gt, spec, tmp_path / "draft.hdf5")
    _check_figures(gt, spec, report, data)
    assert [b.lying_stamps for b in report.bags] == [{cb.TRACKER: lying} if lying else {}] * len(gt.bags)
