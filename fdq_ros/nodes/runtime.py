"""The one node runtime: the Jazzy `main` every fdq node uses (init, spin, clean shutdown, a clear exit on
bad input), the executor they spin on, and `NodeGraph` for running several nodes in one process."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from fdq_core import shutdown
from fdq_core.errors import EXPECTED, FdqError, error_exit

EXECUTOR_ENV = "FDQ_EXECUTOR"
EXECUTORS = ("events", "single")


def executor_kind(kind: str | None = None) -> str:
    """`kind`, else $FDQ_EXECUTOR, else "events"; a ValueError naming the variable if unknown.
    Tools call it before they create anything, so a bad setting leaves nothing behind."""
    kind = kind or os.environ.get(EXECUTOR_ENV) or "events"
    if kind not in EXECUTORS:
        raise ValueError(f"executor {kind!r} (set by {EXECUTOR_ENV}?): use one of {EXECUTORS}")
    return kind


def make_executor(context: Any = None, kind: str | None = None) -> Any:
    """The executor every fdq node and tool spins on: `kind`, else $FDQ_EXECUTOR, else "events".

    events: rclpy's EventsExecutor (in Jazzy since rclpy 7.1.4, under rclpy.experimental). It
    dispatches from C++ instead of rebuilding a Python wait set for every callback, which the
    lock-step loop pays eight times per sim step (7 messages out, one command back): the sim arm
    runs at about 0.9x of bare robosuite with it, about 0.8x without (benchmarks/bench_sim_arm.py),
    and the policy node's round trip in one process falls from 0.70 to 0.25 ms.
    single: rclpy's SingleThreadedExecutor, the fallback if the events executor misbehaves.
    """

    kind = executor_kind(kind)
    context = context if context is not None else rclpy.get_default_context()
    if kind == "events":
        return EventsExecutor(context=context)

    return SingleThreadedExecutor(context=context)


def spin(executor: Any, period_s: float = 0.1) -> None:
    """Spin until the executor's context is shut down (Ctrl-C, SIGTERM, rclpy.shutdown).

    A spin_once loop rather than executor.spin(): the events executor's spin() does not return
    once a signal has shut its context down (it busy-loops at 100% CPU), its spin_once does.
    """
    while executor.context.ok():
        spin_once_unless_shut_down(lambda: executor.spin_once(timeout_sec=period_s), executor.context.ok)


def spin_once_unless_shut_down(spin_once: Callable[[], None], ok: Callable[[], bool]) -> None:
    """One `spin_once()`. A signal that shuts the context down between the caller's ok() check and the
    spin makes rclpy raise RCLError ("context is not valid") instead of returning: that is the shutdown
    it is, and the caller's loop ends on ok() (seen in CI on SIGINT). An RCLError on a live context is raised."""
    from rclpy._rclpy_pybind11 import RCLError

    try:
        spin_once()
    except RCLError:
        if ok():
            raise


def run_node(make_node: Callable[[], Node], name: str, args: list[str] | None = None,
             input_errors: tuple[type[BaseException], ...] = EXPECTED,
             on_exit: Callable[[Any], None] | None = None,
             done: Callable[[Any], bool] | None = None) -> None:
    """`rclpy.init(args)`, spin the node until Ctrl-C/SIGTERM/shutdown, destroy it, shut down.

    FdqError and `input_errors` raised while building the node (bad parameter, spec or file) are
    printed as one line naming the node (fdq_core.errors.error_exit) and exit with status 2 instead
    of a traceback. `on_exit(node)` runs after
    the node is destroyed (e.g. to say what it wrote). With `done(node)`, the node also ends (exit 0)
    once that is true, a last second spun first so that what it published last is delivered.
    """
    run_nodes([(name, make_node, on_exit, done)], name, args, input_errors)


NodeEntry = tuple[str, Callable[[], Node], Callable[[Any], None] | None, Callable[[Any], bool] | None]


def run_nodes(entries: Sequence[NodeEntry], prog: str, args: list[str] | None = None,
              input_errors: tuple[type[BaseException], ...] = EXPECTED) -> None:
    """`run_node` for several nodes in one process on one executor (the launch-free bring-up):
    entries (name, make_node, on_exit, done) are built in order, each node reading its parameters by
    its name (a params file's section); the process ends on Ctrl-C/SIGTERM, or once every node that
    has a `done` is done. A node that cannot be built is one line naming it, exit 2; those built
    before it are destroyed, in reverse order, as at every end."""
    init_ros(prog, args)
    built: list[tuple[Node, NodeEntry]] = []
    code = 0
    current = prog
    try:
        executor = make_executor()
        for entry in entries:
            current = entry[0]
            node = entry[1]()
            built.append((node, entry))
            executor.add_node(node)
        current = prog
        ends = [(node, entry[3]) for node, entry in built if entry[3] is not None]
        if not ends:
            spin(executor)
        else:
            while executor.context.ok() and not all(is_done(node) for node, is_done in ends):
                spin_once_unless_shut_down(lambda: executor.spin_once(timeout_sec=0.1), executor.context.ok)
            flush_until = time.monotonic() + 1.0
            while executor.context.ok() and time.monotonic() < flush_until:
                spin_once_unless_shut_down(lambda: executor.spin_once(timeout_sec=0.1), executor.context.ok)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FdqError,) + input_errors as exc:
        code = error_exit(current, exc)
    finally:
        for node, entry in reversed(built):
            node.destroy_node()
            if entry[2] is not None:
                entry[2](node)
        rclpy.try_shutdown()
    if code:
        sys.exit(code)


def init_ros(prog: str, args: list[str] | None = None) -> None:
    """`rclpy.init(args)`; ROS arguments rcl cannot read (a missing or broken `--params-file`) are one
    line naming `prog`, exit 2, instead of rclpy's RCLError traceback."""
    from rclpy._rclpy_pybind11 import RCLError

    argv = list(sys.argv if args is None else args)
    for flag, path in zip(argv, argv[1:], strict=False):
        if flag == "--params-file" and not Path(path).is_file():  # else rcl logs its own line first
            sys.exit(error_exit(prog, ValueError(f"--params-file {path} does not exist")))
    try:
        rclpy.init(args=args)
    except RCLError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        sys.exit(error_exit(prog, ValueError(f"bad ROS arguments: {lines[0] if lines else exc}")))


def spin_until(executor, done: Callable[[], bool], timeout_s: float = 30.0, step_s: float = 0.01) -> bool:
    """spin_once until `done()` (True) or `timeout_s` passes (False).

    Raises ExternalShutdownException once the executor's context is shut down (Ctrl-C/SIGTERM land
    there), so a tool waiting on its nodes stops at once instead of spinning a dead context until
    its timeout.
    """

    deadline = time.monotonic() + timeout_s
    while not done():
        if not executor.context.ok():
            raise ExternalShutdownException()
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=step_s)
    return True


def interrupt_on_signals() -> AbstractContextManager[None]:
    """`with interrupt_on_signals():` the shutdown rule (fdq_core.shutdown) in a tool that runs nodes
    on its own Context: SIGINT and SIGTERM raise KeyboardInterrupt naming the signal.

    rclpy's handler only shuts down the default context and then defers to the previous handler;
    when a tool was started with SIGINT ignored (a background job of a non-interactive shell) or is
    stopped with SIGTERM, nothing would stop it. Enter it before rclpy.init so rclpy chains to it.
    """
    return shutdown.interrupt_on_signals()


def close_nodes(executor, nodes, context=None) -> None:
    """Remove and destroy `nodes`, shut the executor down and, when given, the tool's own context."""
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()
    if context is not None:
        context.try_shutdown()


def child_env(domain_id: int | None = None) -> dict[str, str]:
    """The environment for a node run as its own process (`python -m fdq_ros.nodes.sim_arm ...`): this
    checkout first on PYTHONPATH, localhost-only discovery, the default RMW, and `domain_id` if given."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.pop("RMW_IMPLEMENTATION", None)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    return env


class NodeGraph:
    """Several nodes in this process on one executor: what collect, evaluate, the benchmarks and the
    tests each need (a context, an executor, waiting for connections, spinning until something holds,
    and a teardown that leaves nothing running).

        with NodeGraph(domain_id=7) as graph:
            sim = graph.add(SimArmNode(spec, context=graph.context, ...))
            graph.wait_for(lambda: connected(sim), 20.0, "nodes did not discover each other")

    `context`: an initialised rclpy Context to use (it stays up on close); else the graph makes its own
    on `domain_id` and shuts it down on close. The executor kind is checked first, so a bad
    $FDQ_EXECUTOR fails before anything is created.
    """

    def __init__(self, context: Any = None, domain_id: int | None = None, kind: str | None = None) -> None:
        self.kind = executor_kind(kind)
        self.own_context = context is None
        if context is None:
            context = rclpy.context.Context()
            kw: dict[str, Any] = {"args": [], "context": context}
            if domain_id is not None:
                kw["domain_id"] = int(domain_id)
            rclpy.init(**kw)
        self.context = context
        self.executor = make_executor(context, self.kind)
        self.nodes: list[Node] = []
        self._closed = False

    @property
    def domain_id(self) -> int:
        return int(self.context.get_domain_id())

    def add(self, node: Any) -> Any:
        """Put `node` on the executor (it is destroyed on close); returns it."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, done: Callable[[], bool], timeout_s: float, step_s: float = 0.01) -> bool:
        """`spin_until` on this graph's executor: True once done(), False after timeout_s."""
        return spin_until(self.executor, done, timeout_s, step_s)

    def wait_for(self, done: Callable[[], bool], timeout_s: float, what: str,
                 error: type[Exception] = RuntimeError) -> None:
        """Spin until done(), or raise `error` saying `what` did not happen within timeout_s."""
        if not self.spin_until(done, timeout_s):
            raise error(f"{what} within {timeout_s:g} s")

    def spin_once(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def close(self) -> None:
        """Destroy the nodes, shut the executor down and the graph's own context (idempotent)."""
        if not self._closed:
            self._closed = True
            close_nodes(self.executor, self.nodes, self.context if self.own_context else None)

    def __enter__(self) -> NodeGraph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
