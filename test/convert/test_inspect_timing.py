"""fdq-inspect's draft timing on shapes a real cell records (probe defects D4, D5, D6, D8, D10): a
JointTrajectory step part whose header stamps are all zero (unset: "start now") is aligned on its
receive time; a success published once per episode, logged after the episode's last command, gets
no negative delay (only a flag published at every tick reports the tick it follows); a teleop stream
much faster than every observation is stepped on the observation's grid with its commands averaged;
random bytes named .mcap are "not an MCAP file"; an event-like flag's successes are its set
messages; periods print rounded. Each draft is converted as written and checked against the values
the bag was written from."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import yaml

from fdq_ros.convert.converter import convert_bags
from fdq_ros.convert.inspect import inspect_bags, main

TS = bb.TS
T0 = 1_700_000_000 * 10**9  # wall-clock receive times, as a real cell's
MS = 1_000_000
ARM = "/arm/trajectory"
STATE = "/joint_states"
SUCCESS = "/task/success"
TELEOP = "/teleop/twist_cmd"
JOINTS = [f"joint_{i}" for i in range(1, 7)]
CELL_TYPES = {ARM: "trajectory_msgs/msg/JointTrajectory", STATE: "sensor_msgs/msg/JointState",
              SUCCESS: "std_msgs/msg/Bool"}
TELEOP_TYPES = {TELEOP: "geometry_msgs/msg/TwistStamped", STATE: "sensor_msgs/msg/JointState",
                SUCCESS: "std_msgs/msg/Bool"}


def _time(ns: int) -> object:
    return TS.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int) -> object:
    return TS.types["std_msgs/msg/Header"](stamp=_time(ns), frame_id="base_link")


def _trajectory(stamp: int, q: np.ndarray) -> object:
    t = TS.types
    point = t["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=q, velocities=np.zeros(0), accelerations=np.zeros(0), effort=np.zeros(0),
        time_from_start=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=100 * MS))
    return t["trajectory_msgs/msg/JointTrajectory"](header=_header(stamp), joint_names=list(JOINTS), points=[point])


def _joint_state(stamp: int, q: np.ndarray) -> object:
    return TS.types["sensor_msgs/msg/JointState"](header=_header(stamp), name=list(JOINTS), position=q,
                                                  velocity=np.zeros(len(q)), effort=np.zeros(0))


def _twist(stamp: int, v: np.ndarray) -> object:
    t = TS.types
    vec = t["geometry_msgs/msg/Vector3"]
    return t["geometry_msgs/msg/TwistStamped"](header=_header(stamp), twist=t["geometry_msgs/msg/Twist"](
        linear=vec(*v[:3].tolist()), angular=vec(*v[3:].tolist())))


def _bool(x: bool) -> object:
    return TS.types["std_msgs/msg/Bool"](data=x)


@dataclass
class CellEpisode:
    """One episode of the trajectory cell: the steps' stamps (the commands' header stamps, or their
    receive times where those are zero), the commands' values, and success."""

    steps: list[int]
    actions: np.ndarray
    success: bool
    records: list[bb.Record] = field(default_factory=list)


def _cell_episode(e: int, n: int, success: bool, rng: np.random.Generator, zero_stamp: bool) -> CellEpisode:
    """A 10 Hz JointTrajectory arm (stamp 0 when `zero_stamp`, else receive time - 0.3 ms), a 50 Hz
    stamped /joint_states from 0.3 s before the first command to 0.3 s after the last, and, in a
    successful episode, one Bool True logged 20-38 ms after the last command (a task monitor)."""
    start = T0 + e * 30 * 10**9
    logs = [start + k * 100 * MS + int(rng.integers(-1500, 1500)) * 1000 for k in range(n)]
    acts = np.round((0.2 * np.sin(0.3 * np.arange(n)[:, None] + np.arange(6) + e)) * 2**20) / 2**20
    ep = CellEpisode([log - (0 if zero_stamp else 300_000) for log in logs], acts, success)
    for log, q in zip(logs, acts, strict=True):
        ep.records.append(bb.Record(log, ARM, _trajectory(0 if zero_stamp else log - 300_000, q)))
    for t in range(start - 300 * MS, logs[-1] + 300 * MS, 20 * MS):
        ep.records.append(bb.Record(t + MS, STATE, _joint_state(t, np.full(6, 1e-9 * (t - T0)))))
    if success:
        ep.records.append(bb.Record(logs[-1] + int(rng.integers(20, 38)) * MS, SUCCESS, _bool(True)))
    return ep


def _cell(tmp_path: Path, *, zero_stamp: bool, one_bag: bool = False,
          steps: tuple[int, ...] = (34, 41, 29, 45), successes: tuple[bool, ...] = (True, False, True, True)
          ) -> tuple[list[Path], list[CellEpisode]]:
    """The trajectory cell's episodes as one bag per episode (every bag declares the success topic,
    a failed one with no message on it), or as one bag."""
    rng = np.random.default_rng(5)
    eps = [_cell_episode(e, n, ok, rng, zero_stamp) for e, (n, ok) in enumerate(zip(steps, successes, strict=True))]
    if one_bag:
        return [bb.write_rosbags(tmp_path / "cell", sorted(r for ep in eps for r in ep.records), types=CELL_TYPES)], eps
    return [bb.write_rosbags(tmp_path / "bags" / f"ep_{e:02d}", sorted(ep.records), types=CELL_TYPES)
            for e, ep in enumerate(eps)], eps


def _draft(bags: list[Path], tmp_path: Path) -> tuple[str, dict, str]:
    """The draft fdq-inspect writes for `bags` (text, parsed) and its printed summary."""
    summary = inspect_bags(bags)
    text = summary.draft_spec("cell")
    (tmp_path / "draft.yaml").write_text(text)
    return text, yaml.safe_load(text), summary.format()


def _convert(bags: list[Path], tmp_path: Path) -> dict[str, np.ndarray]:
    report = convert_bags(bags, tmp_path / "draft.yaml", tmp_path / "out.hdf5")
    assert report.dropped == 0 or report.kept, report.format()
    with h5py.File(tmp_path / "out.hdf5") as f:
        return {k: f[k][()] for k in f}


def _check_cell(data: dict[str, np.ndarray], eps: list[CellEpisode]) -> None:
    """Every command a transition at its step stamp with its values; a success a terminal on the
    episode's last command."""
    by_stamp = {t: (e, k) for e, ep in enumerate(eps) for k, t in enumerate(ep.steps)}
    rows = [by_stamp[int(s)] for s in data["stamps_ns"].tolist()]
    assert len(rows) == sum(len(ep.steps) for ep in eps)
    for i, (e, k) in enumerate(rows):
        np.testing.assert_array_equal(data["actions"][i], eps[e].actions[k].astype(np.float32))
        assert bool(data["terminals"][i]) == (eps[e].success and k == len(eps[e].steps) - 1), (e, k)
    assert int(data["terminals"].sum()) == sum(ep.success for ep in eps)


def test_a_zero_stamped_trajectory_step_part_is_aligned_on_receive_time(tmp_path):
    """D4: every header stamp of the JointTrajectory arm is zero. The draft gives it `stamp: log` (the
    steps are its receive times), the summary has no latency for it (an unset stamp is not "another
    clock"), no note says the command stamps are on another clock, and the draft converts every
    command with its values."""
    bags, eps = _cell(tmp_path, zero_stamp=True)
    text, draft, printed = _draft(bags, tmp_path)
    assert draft["alignment"]["topics"][ARM] == {"stamp": "log"}, text
    assert "another clock" not in text and "other clock" not in printed and "different clocks" not in printed
    assert f"timing {ARM}: {{stamp: log}}" in printed
    assert "the draft places it by receive time (stamp: log)" in printed
    assert inspect_bags(bags).totals[ARM].latency_ms is None
    _check_cell(_convert(bags, tmp_path), eps)


def test_a_once_per_episode_success_gets_no_negative_delay(tmp_path):
    """D5: a success published once, 20-38 ms after the episode's last 10 Hz command: placed by its
    receive time as is (a -0.04 s delay put it before that command's step, which was dropped as
    after the terminal); every command is kept, each success a terminal on the last one."""
    bags, eps = _cell(tmp_path, zero_stamp=False)
    text, draft, printed = _draft(bags, tmp_path)
    assert SUCCESS not in (draft["alignment"].get("topics") or {}), text
    assert "events, not one per control tick: placed by receive time as is" in str(inspect_bags(bags).guess.timing)
    assert f"timing {SUCCESS}" not in printed
    _check_cell(_convert(bags, tmp_path), eps)


def test_an_event_like_successes_are_its_set_messages_and_periods_print_rounded(tmp_path):
    """D10: one bag, three True messages (never reset to False): three successes, not one rising
    edge; no period printed unrounded (16.6667 ms)."""
    bags, eps = _cell(tmp_path, zero_stamp=False, one_bag=True)
    summary = inspect_bags(bags)
    assert summary.guess.successes == 3
    text, _draft_data, printed = _draft(bags, tmp_path)
    assert "set 3 time(s)" in printed and "set 3 time(s)" in text and "set 1 time(s)" not in printed
    assert not re.search(r"\d\.\d{4,} ms", printed + text)


def _teleop(tmp_path: Path, rate_hz: float = 90.0, state_hz: float = 30.0,
            durations: tuple[float, ...] = (1.8, 2.2, 1.6, 2.0)) -> tuple[Path, list[tuple[np.ndarray, np.ndarray]]]:
    """One bag: a stamped TwistStamped teleop at `rate_hz` (stopping 1.5 s between episodes), a stamped
    /joint_states at `state_hz`, a 10 Hz success Bool (True from the end of every other episode until
    the next starts). Returns the bag and per episode (stamps, twists)."""
    rng = np.random.default_rng(9)
    records: list[bb.Record] = []
    truth = []
    t = T0 + 500 * MS
    spans = []
    for e, d in enumerate(durations):
        n = round(d * rate_hz)
        stamps = (t + np.arange(n) * 1e9 / rate_hz + rng.normal(0, 0.3 * MS, n)).astype(np.int64)
        v = np.round(0.2 * np.sin(np.arange(n)[:, None] * 0.05 + np.arange(6) + e) * 2**16) / 2**16
        for st, x in zip(stamps.tolist(), v, strict=True):
            records.append(bb.Record(st + int(rng.integers(200, 800)) * 1000, TELEOP, _twist(st, x)))
        truth.append((stamps, v))
        spans.append((t, int(stamps[-1]) + 5 * MS, e % 2 == 0))
        t = int(stamps[-1]) + 1500 * MS
    end = t
    for st in np.arange(T0, end, 1e9 / state_hz).astype(np.int64).tolist():
        st += int(rng.normal(0, 0.3 * MS))
        records.append(bb.Record(st + 2 * MS, STATE, _joint_state(st, np.full(6, 1e-9 * (st - T0)))))
    for lg in range(T0 + 50 * MS, end, 100 * MS):
        done = any(e1 <= lg and (i + 1 == len(spans) or lg < spans[i + 1][0]) and ok
                   for i, (_s0, e1, ok) in enumerate(spans))
        records.append(bb.Record(lg, SUCCESS, _bool(done)))
    return bb.write_rosbags(tmp_path / "teleop", sorted(records), types=TELEOP_TYPES), truth


def test_a_command_much_faster_than_the_observations_is_stepped_on_their_grid(tmp_path, capsys):
    """D6: a 90 Hz teleop twist with the fastest observation (/joint_states) at 30 Hz. One step per
    command gave 2/3 of the transitions next_obs == obs; the draft steps on the 30 Hz grid with
    `aggregate: mean` (GUESS, with a NOTE saying why), and the draft converts as written with every
    action the mean of the commands stamped in its period [t, t + 1/30 s)."""
    bag, truth = _teleop(tmp_path)
    draft_path = tmp_path / "draft.yaml"
    assert main([str(bag), "--spec-out", str(draft_path)]) == 0
    printed = capsys.readouterr().out
    text = draft_path.read_text()
    draft = yaml.safe_load(text)
    assert draft["control_rate_hz"] == 30.0 and draft["alignment"]["step_source"] == "grid"
    assert draft["command"]["aggregate"] == "mean"
    assert "# NOTE: " + TELEOP + " (90 Hz) is 3.0x faster than the fastest observation topic" in text
    assert "step_source: grid   # GUESS" in text and "aggregate: mean   # GUESS" in text
    assert "on the 30 Hz grid (step_source: grid, aggregate: mean)" in printed
    assert not re.search(r"\d\.\d{4,} ms", printed + text)
    report = convert_bags([bag], draft_path, tmp_path / "out.hdf5")
    with h5py.File(tmp_path / "out.hdf5") as f:
        data = {k: f[k][()] for k in f}
    period = round(1e9 / 30.0)
    stamps = np.concatenate([s for s, _v in truth])
    values = np.concatenate([v for _s, v in truth])
    assert report.kept >= 0.95 * len(stamps) / 3, report.format()
    for i, t in enumerate(data["stamps_ns"].tolist()):
        window = (stamps >= t) & (stamps < t + period)
        assert window.any()
        np.testing.assert_allclose(data["actions"][i], values[window].mean(axis=0).astype(np.float32), atol=1e-7)
    same = np.all(data["observations"] == data["next_observations"], axis=1)
    assert same.mean() < 0.1, same.mean()


def test_a_command_at_the_observations_rate_keeps_one_step_per_command(tmp_path):
    """D6's threshold: a 40 Hz command with 30 Hz observations (1.33x, under 1.5x) keeps step_source:
    command at the command's rate, no aggregate."""
    bag, _truth = _teleop(tmp_path, rate_hz=40.0)
    draft = yaml.safe_load(inspect_bags([bag]).draft_spec("teleop"))
    assert draft["control_rate_hz"] == 40.0 and draft["alignment"]["step_source"] == "command"
    assert "aggregate" not in draft["command"]
