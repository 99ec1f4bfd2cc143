"""Policy node: serves an exported policy (.pt2) over the task spec's topics.

Why a node: the deployed policy must see exactly what it was trained on, so it reads the same task
spec the recorder and converter read (the spec embedded in the policy file by default) and refuses a
spec whose features or dimensions differ from the policy's. Two modes:

- lockstep: a command is published as soon as every observation topic has delivered a message with
  the same, new header stamp (one answer per sim step; the command carries that stamp).
- timer: at the control rate, the latest message of each observation topic is used (the mode for a
  real robot's topics: unstamped types, mixed rates); commands carry the node's clock, header stamps
  off it by more than alignment.max_stamp_skew_s are refused, and a topic (or tf chain) ages from its stamp.

The observation is assembled as the converter assembles a step (fdq_ros.spec.observation): the latest
values of each topic, of each tf chain (composed from /tf and /tf_static by fdq_ros.spec.tf), then
the derived blocks, so a deployed policy sees exactly the dataset's values.

Safety: a command is never NaN/inf nor out of the spec's bounds (a NaN action is dropped and
counted, an out-of-bounds one clipped and counted). An observation message of the wrong size, with
wrong joint names or with NaN/inf is skipped and counted. A watchdog checks the age of the newest
observation; after its window it either stops commanding or sends the safe command (`on_stale`; per part:
fdq_ros.nodes.policy_guard.SafeCommand), and reports it. Ages are measured on the node's clock (ROS time: the wall clock, or
/clock with `use_sim_time`), so a lock-step simulator that stands still while its machine is busy
does not trip the watchdog, and a real cell's node ages its inputs in wall seconds. Diagnostics go to /diagnostics (diagnostic_msgs/DiagnosticArray).

Dynamics monitor (`monitor`, off by default): each transition the node served (the observation it
acted on, the command it sent, the next assembled observation) is scored by the monitor exported with
the policy; the score, its running mean and a level (OK/WARN/ERROR from calibrated quantiles) go to
~/dynamics_score and /diagnostics, and with `monitor_stop_after` the node sends the safe command from
then on (fdq_ros.nodes.monitoring).

    ros2 run fdq_ros policy --ros-args -p policy:=runs/lift/policy.pt2 -p mode:=lockstep
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fdq_core.inference import LoadedPolicy
from fdq_ros.nodes.commands import CommandPublisher
from fdq_ros.nodes.monitoring import (
    DynamicsMonitor,
    TransitionMonitor,
    load_monitor,
    resolve_monitor_path,
)
from fdq_ros.nodes.params import load_config, node_kwargs
from fdq_ros.nodes.policy_config import MODES as MODES  # re-exported: imported from here
from fdq_ros.nodes.policy_config import ON_STALE as ON_STALE
from fdq_ros.nodes.policy_config import PolicyNodeConfig as PolicyNodeConfig
from fdq_ros.nodes.policy_guard import SafeCommand, refuse_runtime_changes, stamp_skew_s
from fdq_ros.nodes.policy_report import InferenceStats, log_start, monitor_status
from fdq_ros.nodes.runtime import run_node
from fdq_ros.spec import codec as cv
from fdq_ros.spec.contract import check_policy_matches_spec, spec_from_metadata
from fdq_ros.spec.extractor import topic_reader
from fdq_ros.spec.observation import observation_assembler
from fdq_ros.spec.task_spec import (
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TF_TYPE,
    TaskSpec,
    load_task_spec,
)
from fdq_ros.spec.tf import TfChains

DIAGNOSTICS_TOPIC = "/diagnostics"
SCORE_TOPIC = "~/dynamics_score"  # geometry_msgs/Vector3Stamped: x step score, y running mean, z level (0/1/2)

ANSWERED_KEPT = 64  # lockstep: how many recent stamps are remembered as answered
FLOAT32_MAX = float(np.finfo(np.float32).max)  # an observation value beyond it is inf to the policy


class PolicyNode(Node):
    """Observation topics in, one command per control step out; watchdog and /diagnostics."""

    def __init__(self, spec: TaskSpec | None = None, policy: LoadedPolicy | None = None,
                 monitor: DynamicsMonitor | None = None, config: PolicyNodeConfig | None = None,
                 **kwargs: Any) -> None:
        super().__init__("policy", **node_kwargs(config, kwargs))
        self.config = load_config(self, PolicyNodeConfig)
        self.add_on_set_parameters_callback(refuse_runtime_changes((), self.get_logger()))
        self._serve(spec, policy, monitor)

    # commanding; a managed node (fdq_ros.nodes.managed_policy) is not until activated
    active: bool = True

    def _serve(self, spec: TaskSpec | None, policy: LoadedPolicy | None, monitor: DynamicsMonitor | None) -> None:
        """Load and check the policy and the spec, subscribe, publish, start the watchdog's timer."""
        c = self.config
        self.mode, self.on_stale, self.log_throttle_s = c.mode, c.on_stale, c.log_throttle_s
        self.stale_timeout_s, self.diagnostics_period_s = c.stale_timeout_s, c.diagnostics_period_s
        self.policy = policy = policy if policy is not None else self._load_policy(c)
        self.spec = spec = spec if spec is not None else self._load_spec(c, policy)
        check_policy_matches_spec(policy.metadata, spec, policy.path)
        if c.control_rate_hz and abs(c.control_rate_hz - spec.control_rate_hz) > 1e-9:
            raise ValueError(f"policy: control_rate_hz {c.control_rate_hz:g} but the policy was trained at "
                             f"{spec.control_rate_hz:g} Hz (its task spec's rate) -> leave control_rate_hz at 0")
        self.rate_hz = spec.control_rate_hz
        self.safe = SafeCommand(spec)
        if monitor is None and (monitor_path := resolve_monitor_path(c.monitor, policy.path)) is not None:
            monitor = load_monitor(monitor_path, spec.obs_dim, spec.act_dim, spec.feature_names)
        self.monitor = None if monitor is None else TransitionMonitor(
            monitor, c.monitor_window, c.monitor_warn_quantile, c.monitor_error_quantile, c.monitor_stop_after,
            str(getattr(monitor, "path", c.monitor)), c.monitor_warn_score, c.monitor_error_score)
        self._cv = cv
        self._setup_observation(spec)
        self.low, self.high = spec.command.low, spec.command.high
        self._setup_topics(spec, c.qos_depth)
        self.counts = {"observations": 0, "skipped_observations": 0, "skipped_wrong_size": 0, "skipped_nonfinite": 0,
                       "skipped_bad_stamp": 0, "skipped_stamp_skew": 0, "skipped_out_of_order": 0,
                       "skipped_too_soon": 0,
                       "commands": 0, "safe_commands": 0, "clipped_actions": 0, "dropped_nonfinite_actions": 0,
                       "stale_periods": 0}
        self.last_action_finite = True  # the diagnostics level: the current state (the counts keep the history)
        self.stats = InferenceStats()
        self.stale = False
        self._stale_since = 0.0
        self._diag_last_time = self._now()
        self._diag_last_commands = 0
        period = 1.0 / self.rate_hz
        self._min_step_ns = round(0.9e9 * period)  # lockstep: a complete stamp sooner after the last one is not a step
        # One timer does the watchdog (and, in timer mode, the control step) and the diagnostics:
        # fewer entities in the wait set keep the executor's per-message cost down.
        self._tick_s = period if self.mode == "timer" else min(period, self.stale_timeout_s / 2)
        self._next_diag = self._now() + self.diagnostics_period_s
        self.create_timer(self._tick_s, self._on_tick)
        self._diag_last_skew, self.no_clock = 0, False
        if self.get_parameter("use_sim_time").value:  # a ROS-time timer stands still until /clock moves
            self.create_timer(1.0, self._check_clock, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._log_start()

    @staticmethod
    def _load_policy(c: PolicyNodeConfig) -> LoadedPolicy:
        if not c.policy:
            raise ValueError("policy: set the `policy` parameter to an exported .pt2 or .onnx file")
        return LoadedPolicy(c.policy, num_threads=c.num_threads, backend=c.inference_backend)

    @staticmethod
    def _load_spec(c: PolicyNodeConfig, policy: LoadedPolicy) -> TaskSpec:
        spec = load_task_spec(c.task) if c.task else spec_from_metadata(policy.metadata, policy.path)
        if spec is None:
            raise ValueError(f"policy: {policy.path} carries no task spec; set the `task` parameter to the spec "
                             "it was trained with")
        return spec

    def _now(self) -> float:
        """Seconds on the node's clock (ROS time: /clock under use_sim_time), what the watchdog ages on."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _setup_observation(self, spec: TaskSpec) -> None:
        """Per input stream (spec.observation_streams: the observation topics, then one per tf chain): its
        latest values, assembled into the observation by the converter's own function
        (fdq_ros.spec.observation) when a command is computed. Topics are read with the converter's
        per-topic reader (fdq_ros.spec.extractor.topic_reader), tf chains composed by fdq_ros.spec.tf."""
        self.topics: list[str] = spec.observation_streams
        by_receive = [t for t in spec.observation_layout if spec.timing(t).stamp != "header"]
        if self.mode == "lockstep" and by_receive:
            raise ValueError(f"policy: mode lockstep answers each header stamp that every observation topic shares, "
                             f"but the task spec times {by_receive} by receive time (stamp log, or a type without "
                             "header) -> use mode timer")
        self._readers = {t: topic_reader(spec, t, what=f"{t} ({layout.type})").extract
                         for t, layout in spec.observation_layout.items()}
        self._assemble = observation_assembler(spec)
        self._parts: list[tuple[float, ...] | None] = [None] * len(self.topics)
        self._tf = TfChains.for_spec(spec) if spec.tf_layout else None
        # stamp of the latest valid message per stream; None: never one (a stamp may be any integer, even
        # negative: a sentinel value would be taken for "never" and the node would stop commanding for good)
        self._stamp: dict[str, int | None] = {t: None for t in self.topics}
        self._recv = {t: 0.0 for t in self.topics}  # receive time of it on the node's clock (s)
        self._clock_started = False  # the node's clock has read more than 0 (under use_sim_time: a /clock came)
        # The converter's hold window per stream (alignment.topics.<topic>.max_age_s; /tf's for the tf
        # chains) where the spec sets one: a held input older than that live is stale, as the converter
        # would drop that step. Elsewhere the node's own stale_timeout_s.
        window = {t: spec.alignment.topics[t].max_age_s for t in spec.alignment.topics}
        self.max_age_s = {t: window.get(t, self.stale_timeout_s) for t in spec.observation_layout}
        for chain in spec.tf_layout.values():
            self.max_age_s[chain.stream] = window.get(TF_TOPIC, self.stale_timeout_s)
        # timer mode, a topic the spec times by header stamp: it counts from stamp + delay_s (the converter's
        # placement), and a stamp further than alignment.max_stamp_skew_s from the node's clock is refused
        self._by_stamp = {t: self.mode == "timer" and spec.timing(t).stamp == "header" for t in spec.observation_layout}
        self._delay = {t: spec.timing(t).delay_s for t in spec.observation_layout}
        self.max_skew_s = spec.alignment.max_stamp_skew_s
        self._have = 0  # topics with at least one valid message
        self._all_since: float | None = None  # when every stream had a message (lockstep: waiting for a stamp)
        # lockstep: the stamps answered lately (insertion order), so a repeated or re-sent stamp is answered once
        self._answered: dict[int, None] = {}
        self._last_obs_time: float | None = None

    def _setup_topics(self, spec: TaskSpec, qos_depth: int) -> None:
        """The command publisher, one subscription per observation topic (and /tf, /tf_static), diagnostics."""
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.commands = CommandPublisher(self, spec, qos)  # every command part on its own topic
        self.pub = self.commands.step_publisher
        for k, topic in enumerate(spec.observation_layout):
            self.create_subscription(cv.message_class(spec.observation_topics[topic]), topic,
                                     self._make_callback(k, topic), qos)
        if self._tf is not None:  # /tf_static is latched: transient local, as tf2's static broadcaster
            try:
                tf_cls = cv.message_class(TF_TYPE)
            except ValueError:
                raise ValueError(f"policy: the task spec's tf features ({', '.join(c.stream for c in spec.tf_layout.values())}) "
                                 f"need {TF_TYPE} for rclpy, which is not installed -> install tf2_msgs "
                                 "(ros-jazzy-tf2-msgs from the ROS apt repository, part of any ROS install)") from None
            static_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                    reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.create_subscription(tf_cls, TF_TOPIC, self._make_tf_callback(False), qos)
            self.create_subscription(tf_cls, TF_STATIC_TOPIC, self._make_tf_callback(True), static_qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.score_pub = None if self.monitor is None else self.create_publisher(Vector3Stamped, SCORE_TOPIC, qos)

    def _log_start(self) -> None:
        log_start(self)

    # -- observations -------------------------------------------------------------------------

    def _make_callback(self, k: int, topic: str) -> Callable[[Any], None]:
        read = self._readers[topic]
        conv_error = self._cv.MessageFieldError
        isfinite = math.isfinite
        # The spec's timing of the topic, as the converter placed its messages: header stamps, or the
        # receive time (an unstamped type, or a stamped one the spec times by `log`).
        stamped = self.spec.timing(topic).stamp == "header"
        by_stamp, delay_s = self._by_stamp[topic], self._delay[topic]
        update = self._update
        timer = self.mode == "timer"  # lockstep answers each stamp as it comes (a sim's are in order)
        skew_ns = round(self.max_skew_s * 1e9)

        def on_message(msg: Any) -> None:
            self.counts["observations"] += 1
            try:
                values = read(msg)
            except (conv_error, ValueError, TypeError) as exc:
                self._skip("skipped_wrong_size", str(exc))
                return
            for v in values:
                if not isfinite(v) or abs(v) > FLOAT32_MAX:  # beyond float32: inf in the policy's input
                    self._skip("skipped_nonfinite", f"{topic}: NaN/inf (or beyond float32) in observation {list(values)}")
                    return
            if stamped:
                st = msg.header.stamp
                stamp = st.sec * 1_000_000_000 + st.nanosec
                if stamp < 0:  # before the epoch: a driver whose clock is not set; no command can carry it
                    self._skip("skipped_bad_stamp", f"{topic}: negative header stamp {stamp} ns")
                    return
                if by_stamp and (now := self._now()) > 0.0 and stamp_skew_s(now, stamp, delay_s) > self.max_skew_s:
                    self._skip("skipped_stamp_skew", f"{topic}: header stamp {stamp * 1e-9:.3f} s (+ delay_s "
                               f"{delay_s:g}) is {stamp_skew_s(now, stamp, delay_s):.3f} s from the node's clock "
                               f"{now:.3f} s (> alignment.max_stamp_skew_s {self.max_skew_s:g})")
                    return
                held = self._stamp[topic]
                # A late message (older, within the skew window): the newer one stays held. Further back is a
                # clock that restarted (a sim reset), whose stamps the skew check above has judged.
                if timer and held is not None and 0 < held - stamp <= skew_ns:
                    self._skip("skipped_out_of_order", f"{topic}: header stamp {stamp * 1e-9:.3f} s is older than the "
                               f"held message's {held * 1e-9:.3f} s (arrived out of order)")
                    return
            else:  # an unstamped type: its receive time on the node's clock
                stamp = self.get_clock().now().nanoseconds
            update(k, topic, values, stamp)
            if by_stamp:  # its age counts from its stamp, not from when it came (a frozen stamp ages)
                self._recv[topic] = stamp * 1e-9 + delay_s

        return on_message

    def _make_tf_callback(self, static: bool) -> Callable[[Any], None]:
        """/tf or /tf_static: the converter's tf composition (fdq_ros.spec.tf), each changed chain a stream."""
        chains = self._tf
        assert chains is not None
        first = len(self.spec.observation_layout)
        streams = self.topics
        isfinite = math.isfinite

        # timer mode, /tf timed by header stamps: a chain's stamp (its newest transform's, + delay_s) ages
        # the chain, as a stamped topic's does, and is checked against the node's clock when a /tf message
        # brought it (a /tf_static message recomposes with transforms checked when they came)
        by_stamp = self.mode == "timer" and chains.header_stamps
        check_skew = by_stamp and not static

        def on_tf(msg: Any) -> None:
            self.counts["observations"] += 1
            now = self.get_clock().now().nanoseconds
            for k, stamp, values in chains.add(msg, static, now):
                stream = streams[first + k]
                if not all(isfinite(v) for v in values):
                    self._skip("skipped_nonfinite", f"{stream}: NaN/inf in the composed transform")
                    continue
                if check_skew and now > 0 and stamp_skew_s(now * 1e-9, stamp, 0.0) > self.max_skew_s:
                    self._skip("skipped_stamp_skew", f"{stream}: its newest transform's stamp {stamp * 1e-9:.3f} s "
                               f"(with /tf's delay_s) is {stamp_skew_s(now * 1e-9, stamp, 0.0):.3f} s from the "
                               f"node's clock {now * 1e-9:.3f} s (> alignment.max_stamp_skew_s {self.max_skew_s:g})")
                    continue
                self._update(first + k, stream, values, stamp)
                if by_stamp:  # its age counts from its stamp (a tracker republishing one frozen pose ages)
                    self._recv[stream] = stamp * 1e-9

        return on_tf

    def _update(self, k: int, stream: str, values: tuple[float, ...], stamp: int) -> None:
        """Stream k has new values: hold them; in lockstep mode, act once every stream has this stamp."""
        self._parts[k] = values
        stamps = self._stamp
        if stamps[stream] is None:
            self._have += 1
            if self._have == len(stamps):
                self._all_since = self._now()
        stamps[stream] = stamp
        now = self._now()
        self._recv[stream] = now
        if self.mode != "lockstep" or self._have < len(stamps) or stamp in self._answered:
            return
        for s in stamps.values():
            if s != stamp:
                return
        last = next(reversed(self._answered), None)
        if last is not None and 0 < stamp - last < self._min_step_ns:  # not a lock-step sim: a live driver
            self.counts["skipped_too_soon"] += 1
            self.get_logger().warning(
                f"lockstep: complete stamps {(stamp - last) * 1e-6:.1f} ms apart, faster than the policy's control "
                f"period ({1e3 / self.rate_hz:.0f} ms): not answered (it would command faster than the "
                "policy was trained for); a live robot's topics need mode:=timer", throttle_duration_sec=self.log_throttle_s)
            return
        self._answered[stamp] = None
        if len(self._answered) > ANSWERED_KEPT:
            del self._answered[next(iter(self._answered))]
        self._last_obs_time = now
        if self.stale:
            self._leave_stale()
        self._act(stamp)

    def observation(self) -> np.ndarray:
        """The held streams assembled into the policy's input buffer (as the converter assembles a step)."""
        obs = self.policy.obs
        obs[:] = self._assemble(self._parts)  # type: ignore[arg-type]  # every stream is held by now
        return obs

    def _skip(self, key: str, why: str) -> None:
        self.counts[key] += 1
        self.counts["skipped_observations"] += 1
        self.get_logger().warning(f"observation skipped: {why} ({self.counts['skipped_observations']} skipped so far)",
                                  throttle_duration_sec=self.log_throttle_s)

    # -- acting -------------------------------------------------------------------------------

    def _act(self, stamp: int) -> None:
        """Act on the held observation (newest stamp `stamp`). Lockstep: the command carries `stamp` (the
        sim step it answers); timer: the node's clock at publish time (what a servo ages it by)."""
        if not self.active:
            return
        t0 = time.perf_counter()
        obs = self.observation()
        if self.monitor is not None:  # its time stays out of the inference statistics
            t1 = time.perf_counter()
            if self._monitor_step(obs, stamp):
                return
            t0 += time.perf_counter() - t1
        action = self.policy.infer()
        self.stats.add(time.perf_counter() - t0)
        if not np.isfinite(action).all():
            self.last_action_finite = False
            self.counts["dropped_nonfinite_actions"] += 1
            self.get_logger().error(f"policy returned a non-finite action {action.tolist()}: not published "
                                    f"({self.counts['dropped_nonfinite_actions']} so far)",
                                    throttle_duration_sec=self.log_throttle_s)
            if self.monitor is not None:
                self.monitor.interrupt()
            return
        if (action < self.low).any() or (action > self.high).any():
            action = np.clip(action, self.low, self.high)
            self.counts["clipped_actions"] += 1
        self.commands.publish(action, stamp if self.mode == "lockstep" else self._now_ns())
        self.safe.sent(action)
        self.counts["commands"] += 1
        self.last_action_finite = True
        if self.monitor is not None:
            self.monitor.sent(obs, action)

    def _monitor_step(self, obs: np.ndarray, stamp: int) -> bool:
        """Score the last transition (before acting, so a stop applies to this step); True: stopped, the
        safe command went out instead of the policy's."""
        m = self.monitor
        assert m is not None and self.score_pub is not None
        step = m.observe(obs)
        if step is not None:
            msg = Vector3Stamped()
            msg.header.stamp = self._cv.ns_to_stamp(stamp)
            msg.vector.x, msg.vector.y, msg.vector.z = step.score, step.mean, float(step.level)
            self.score_pub.publish(msg)
            if step.tripped:
                self.get_logger().error(
                    f"dynamics monitor: {m.consecutive_errors} consecutive ERROR steps (running mean {step.mean:.4g} "
                    f"> {m.error:.4g}): sending the safe command instead of the policy's until the node restarts")
        if not m.stopped:
            return False
        m.sent(obs, self._publish_safe(stamp))  # still scored: the world's answer to the safe command
        return True

    def _publish_safe(self, stamp: int | None = None) -> np.ndarray:
        """The safe command (fdq_ros.nodes.policy_guard.SafeCommand), stamped `stamp` in lockstep, else now."""
        command = self.safe.command()
        ready = self.safe.ready()
        if not self.active or not any(ready):
            return command
        self.commands.publish(command, stamp if stamp is not None and self.mode == "lockstep" else self._now_ns(),
                              ready)
        if all(ready):  # a part held before it ever sent keeps nothing to hold (not the spec's 0 filler)
            self.safe.sent(command)
        self.counts["safe_commands"] += 1
        return command

    def _now_ns(self) -> int:
        return max(self.get_clock().now().nanoseconds, 0)

    def _obs_age(self, now: float) -> float | None:
        """Seconds since the newest complete observation (lockstep) / the oldest topic's latest (timer)."""
        if self.mode == "lockstep":
            return None if self._last_obs_time is None else now - self._last_obs_time
        if self._have < len(self.topics):
            return None
        return now - min(self._recv.values())

    def stale_topics(self, now: float) -> list[str]:
        """Timer mode: the topics whose latest message is older than their hold window (max_age_s)."""
        if self.mode == "lockstep" or self._have < len(self.topics):
            return []
        return [t for t in self.topics if now - self._recv[t] > self.max_age_s[t]]

    def _check_stale(self, now: float) -> bool:
        if not self._clock_started:  # sim time before its first /clock reads 0: what came then, came at its start
            if now <= 0.0:
                return False
            self._clock_started = True
            self._recv = {t: now if r <= 0.0 else r for t, r in self._recv.items()}
            if self._last_obs_time is not None and self._last_obs_time <= 0.0:
                self._last_obs_time = now
        age = self._obs_age(now)
        if age is None:
            return False  # nothing received yet: waiting, not stale
        if (age > self.stale_timeout_s) if self.mode == "lockstep" else bool(self.stale_topics(now)):
            if not self.stale:
                self.stale = True
                self._stale_since = now
                self.counts["stale_periods"] += 1
                if self.monitor is not None:  # the next observation is not one step after the last
                    self.monitor.interrupt()
                what = "publishing the safe command" if self.on_stale == "safe_command" else "stopped commanding"
                late = ", ".join(self.stale_topics(now)) or f"{age:.2f} s > {self.stale_timeout_s:g} s"
                self.get_logger().warning(f"observations stale ({late}): {what}")
            return True
        if self.stale:
            self._leave_stale()
        return False

    def _leave_stale(self) -> None:
        self.stale = False
        self.get_logger().info(f"observations fresh again after {self._now() - self._stale_since:.2f} s stale")

    def _on_tick(self) -> None:
        now = self._now()
        stale = self._check_stale(now)
        if stale and self.on_stale == "safe_command":
            self._publish_safe()
        elif not stale and self.mode == "timer" and self._have == len(self.topics):
            self._act(max(s for s in self._stamp.values() if s is not None))
        if self.diagnostics_period_s > 0 and now >= self._next_diag:
            self._next_diag = now + self.diagnostics_period_s
            self.publish_diagnostics()

    # -- diagnostics --------------------------------------------------------------------------

    def diagnostics(self) -> dict[str, Any]:
        """What /diagnostics reports, as plain values."""
        now = self._now()
        elapsed = max(now - self._diag_last_time, 1e-9)
        rate = (self.counts["commands"] - self._diag_last_commands) / elapsed
        inf = self.stats.recent()
        age = self._obs_age(now)
        out: dict[str, Any] = {
            "policy": str(self.policy.path), "mode": self.mode, "stale": self.stale, "inference_backend": getattr(self.policy, "backend", "custom"), "command_rate_hz": rate,
            "inference_ms_p50": float(np.median(inf) * 1e3) if inf.size else float("nan"),
            "inference_ms_max": float(inf.max() * 1e3) if inf.size else float("nan"),
            "last_observation_age_s": float("nan") if age is None else age,
            **self.counts,
        }
        return out

    def publish_diagnostics(self) -> None:
        d = self.diagnostics()
        self._diag_last_time = self._now()
        self._diag_last_commands = self.counts["commands"]
        status = DiagnosticStatus(name=f"fdq policy: {self.spec.name}", hardware_id=self.get_fully_qualified_name())
        skewed = self.counts["skipped_stamp_skew"] - self._diag_last_skew
        self._diag_last_skew = self.counts["skipped_stamp_skew"]
        if not self.active:
            status.level, status.message = DiagnosticStatus.OK, "inactive: not commanding (activate it)"
        elif self.no_clock:
            status.level, status.message = DiagnosticStatus.WARN, "use_sim_time is true but no /clock has arrived"
        elif self.stale:
            status.level, status.message = DiagnosticStatus.WARN, f"observations stale ({self.on_stale})"
        elif skewed:
            status.level = DiagnosticStatus.WARN
            status.message = f"{skewed} observations refused since the last report: header stamp off the node's clock"
        elif self._have < len(self.topics):
            status.level, status.message = DiagnosticStatus.OK, "waiting for observations"
        elif not self.last_action_finite:
            status.level, status.message = DiagnosticStatus.ERROR, "policy produced a non-finite action (dropped)"
        elif self._waiting_for_stamp():
            status.level = DiagnosticStatus.WARN
            status.message = f"waiting for a complete stamp (no header stamp shared by every topic for " \
                             f"{self._now() - (self._all_since or 0.0):.1f} s)"
        else:  # commanding normally (again): OK; the counters say what happened before
            dropped = self.counts["dropped_nonfinite_actions"]
            status.level = DiagnosticStatus.OK
            status.message = f"commanding ({dropped} non-finite actions dropped earlier)" if dropped else "commanding"
        status.values = [KeyValue(key=k, value=(f"{v:.4g}" if isinstance(v, float) else str(v))) for k, v in d.items()]
        arr = DiagnosticArray(status=[status] if self.monitor is None else [status, self._monitor_status()])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


    def _waiting_for_stamp(self) -> bool:
        """Lockstep: every topic has delivered, yet no stamp shared by all of them for stale_timeout_s."""
        return (self.mode == "lockstep" and self._last_obs_time is None and self._all_since is not None
                and self._now() - self._all_since > self.stale_timeout_s)

    def _check_clock(self) -> None:
        """use_sim_time (a steady timer: ROS-time timers wait for /clock): warn while no /clock has come."""
        self.no_clock = self.get_clock().now().nanoseconds <= 0
        if self.no_clock:
            self.get_logger().warning("use_sim_time is true but no /clock has arrived: the node's clock reads 0, "
                                      "nothing is aged or commanded on time", throttle_duration_sec=self.log_throttle_s)
            if self.diagnostics_period_s > 0:
                self.publish_diagnostics()

    def _monitor_status(self) -> DiagnosticStatus:
        return monitor_status(self)


def main(args: list[str] | None = None) -> None:
    """`ros2 run fdq_ros policy --ros-args -p policy:=run/policy.pt2 [-p task:=lift] [-p mode:=timer]`."""

    # bad parameter, spec or policy file (missing, damaged, of another task): one line and exit 2
    run_node(lambda: make_policy_node(args), "policy", args)


def make_policy_node(args: list[str] | None = None) -> Node:
    """The node `main` runs: PolicyNode, or with `-p managed:=true` the lifecycle node, which comes up
    unconfigured and waits for its transitions (fdq_ros.nodes.managed_policy)."""
    from fdq_ros.nodes.params import config_from_ros_args

    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv and config_from_ros_args(PolicyNodeConfig, "policy", argv).managed:
        from fdq_ros.nodes.managed_policy import ManagedPolicyNode

        return ManagedPolicyNode()
    return PolicyNode()


if __name__ == "__main__":
    main()
