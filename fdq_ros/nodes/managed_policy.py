"""The policy node as a managed (lifecycle) node: `ros2 run fdq_ros policy --ros-args -p managed:=true`.

Why: deployment stacks (nav2, ros2_control) bring nodes up through lifecycle transitions, and an
operator holds a policy inactive until told, swaps it without restarting the node, and reads both on
/diagnostics. The plain PolicyNode commands as soon as it runs; this one (rclpy.lifecycle):

- configure: loads and checks the policy and the spec, subscribes and publishes (PolicyNode's own
  set-up); a bad policy file or spec fails the transition with one logged line, nothing held.
- activate: drops the inputs held so far and commands once every input has arrived anew (fresh).
- deactivate: sends the spec's safe command on every part, then stops commanding.
- cleanup / shutdown: destroys what configure made (shutdown from active sends the safe command first).
- swap: setting the `policy` parameter loads the new file at once and checks it against the spec the
  node serves; refused while active unless `swap_while_active`, refused on a mismatch (the old policy
  stays). Unconfigured: the next configure loads it.
- /diagnostics (while configured): the policy file, the lifecycle state, and PolicyNode's values.

The transitions are the standard services (/policy/change_state, /policy/get_state, ...), as
`ros2 lifecycle set /policy configure` drives them on a full ROS 2 install.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from fdq_core.errors import FdqError
from fdq_core.inference import LoadedPolicy
from fdq_ros.nodes.params import load_config, node_kwargs
from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig
from fdq_ros.nodes.policy_guard import refuse_runtime_changes
from fdq_ros.spec.contract import check_policy_matches_spec

OK, FAILED = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
LOAD_ERRORS = (FdqError, ValueError, OSError, RuntimeError)  # what a bad policy file or spec raises


class ManagedPolicyNode(PolicyNode, LifecycleNode):
    """PolicyNode's serving, entered and left by lifecycle transitions (module docstring)."""

    active = False

    def __init__(self, spec: Any = None, policy: Any = None, monitor: Any = None,
                 config: PolicyNodeConfig | None = None, **kwargs: Any) -> None:
        LifecycleNode.__init__(self, "policy", **node_kwargs(config, kwargs))
        self.config = load_config(self, PolicyNodeConfig)
        self._given = (spec, policy, monitor)  # in-process callers' objects, used at each configure
        self._made: list[tuple[Any, Any]] = []  # (destroy, entity) of what configure made
        self.lifecycle_state = "unconfigured"
        self.policy: Any = None
        self.add_on_set_parameters_callback(refuse_runtime_changes(("policy",), self.get_logger()))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"managed policy node, unconfigured: configure it (/policy/change_state) to load "
                               f"{self.config.policy or 'the policy parameter'}")

    # -- transitions --------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        before = self._entities()
        spec, policy, monitor = self._given
        try:
            self._serve(spec, policy, monitor)
        except LOAD_ERRORS as exc:
            self._made = self._new_entities(before)
            self._release()
            self.get_logger().error(f"configure failed: {exc}")
            return FAILED
        self._made = self._new_entities(before)
        return self._entered("inactive")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stamp = dict.fromkeys(self._stamp)  # command only on inputs that arrive from now on
        self._parts = [None] * len(self._parts)
        self._have, self._last_obs_time, self.stale, self._all_since = 0, None, False, None
        self.active = True
        return self._entered("active")

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._publish_safe()
        self.active = False
        return self._entered("inactive")

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return self._entered("unconfigured")

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self._publish_safe()
            self.active = False
        self._release()
        return self._entered("finalized")

    def _entered(self, name: str) -> TransitionCallbackReturn:
        self.lifecycle_state = name
        self.get_logger().info(f"{name}" + (f": {self.policy.path}" if self.policy is not None else ""))
        if name in ("inactive", "active") and self.diagnostics_period_s > 0:
            self.publish_diagnostics()
        return OK

    # -- what configure made -------------------------------------------------------------------

    def _entities(self) -> dict[str, set[Any]]:
        return {"subscription": set(self.subscriptions), "publisher": set(self.publishers),
                "timer": set(self.timers), "service": set(self.services), "client": set(self.clients)}

    def _new_entities(self, before: dict[str, set[Any]]) -> list[tuple[Any, Any]]:
        return [(getattr(self, f"destroy_{kind}"), e) for kind, now in self._entities().items()
                for e in now - before[kind]]

    def _release(self) -> None:
        for destroy, entity in self._made:
            destroy(entity)
        self._made, self.policy, self.monitor = [], None, None

    # -- swapping the policy -------------------------------------------------------------------

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        for p in params:
            if p.name == "policy":
                return self._swap(str(p.value))
        return SetParametersResult(successful=True)

    def _swap(self, path: str) -> SetParametersResult:
        def refused(reason: str) -> SetParametersResult:
            self.get_logger().error(f"policy swap to {path} refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)

        if self.policy is None:  # unconfigured: the next configure loads it
            self.config.policy = path
            return SetParametersResult(successful=True)
        if self.active and not self.config.swap_while_active:
            return refused("the node is active: deactivate it first (or set swap_while_active)")
        if self.monitor is not None:
            return refused("a dynamics monitor belongs to the served policy: cleanup, set policy, configure")
        try:
            new = LoadedPolicy(path, num_threads=self.config.num_threads, backend=self.config.inference_backend)
            check_policy_matches_spec(new.metadata, self.spec, new.path)
        except LOAD_ERRORS as exc:
            return refused(str(exc))
        self.policy, self.config.policy = new, path
        self.get_logger().info(f"policy swapped: now serving {path} ({self.lifecycle_state})")
        return SetParametersResult(successful=True)

    def diagnostics(self) -> dict[str, Any]:
        return {"lifecycle_state": self.lifecycle_state, **super().diagnostics()}
