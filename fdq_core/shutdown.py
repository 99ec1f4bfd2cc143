"""The one shutdown rule of every fdq tool.

SIGINT (Ctrl-C) and SIGTERM (what `kill`, `timeout`, systemd and `docker stop` send) both stop a
tool the same way: whatever it was writing is dropped (outputs go through `fdq_core.atomic`, so
nothing is half-written), one line on stderr says what was kept, and the exit status is 128 + the
signal's number (130 SIGINT, 143 SIGTERM), what a shell reports for a process the signal killed.

    try:
        with interrupt_on_signals():
            work()
    except KeyboardInterrupt as exc:
        return interrupted("fdq-x", exc, "nothing written")

Why a handler of our own: Python turns only SIGINT into KeyboardInterrupt, and not even that when
the process started with SIGINT ignored (a background job of a non-interactive shell); SIGTERM
would end the process at once, with no `finally` run and its temp files left behind.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import NoReturn

SIGNALS = (signal.SIGINT, signal.SIGTERM)

Handler = Callable[[int, FrameType | None], object]

# Signals whose KeyboardInterrupt has not yet reached an `interrupt_on_signals` block. Python runs a
# signal handler in whatever frame is current, and a KeyboardInterrupt raised inside a callback that
# Python calls for itself (a weakref's, a __del__, a finaliser) is printed as "Exception ignored"
# and dropped: the work would run on, publish its output and exit 0 (seen in fdq-convert, 5 of 70
# randomly timed signals). So the signal is also noted here and raised again where it cannot be
# dropped: before any output is published (`fdq_core.atomic`) and when the block ends.
_undelivered: list[int] = []
_depth = [0]  # open interrupt_on_signals blocks of the main thread: the outermost starts with none noted


def raise_interrupt(signum: int, _frame: FrameType | None) -> NoReturn:
    """The handler: raise KeyboardInterrupt carrying the signal's name, so the status can follow it
    (and note the signal, in case the frame it is raised in drops it)."""
    _undelivered.append(signum)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def raise_pending() -> None:
    """Raise the KeyboardInterrupt of a signal whose first raise was dropped by a callback; nothing
    if every signal so far reached its block, or outside any block. Called before an output is
    published."""
    if _undelivered and _depth[0] > 0:
        raise KeyboardInterrupt(signal.Signals(_undelivered[-1]).name)


def signal_of(exc: BaseException) -> signal.Signals:
    """The signal an interrupt came from; SIGINT for a bare KeyboardInterrupt (Python's own Ctrl-C
    handler) or anything else that stopped a tool from outside (rclpy's ExternalShutdownException)."""
    name = exc.args[0] if isinstance(exc, KeyboardInterrupt) and exc.args else None
    if isinstance(name, str) and name in signal.Signals.__members__:
        return signal.Signals[name]
    return signal.SIGINT


def exit_status(stop: int | BaseException) -> int:
    """128 + the signal's number, for a signal number or the exception it raised."""
    signum = signal_of(stop) if isinstance(stop, BaseException) else stop
    return 128 + int(signum)


def interrupted(prog: str, exc: BaseException, kept: str) -> int:
    """Print the rule's one line, `prog: interrupted (SIGTERM); kept`, and return the exit status."""
    print(f"{prog}: interrupted ({signal_of(exc).name}); {kept}", file=sys.stderr)
    return exit_status(exc)


def interrupt_in(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt `exc` is or was raised from, if any. A C extension that calls back into
    Python can wrap the handler's exception in its own (numba: SystemError "returned a result with
    an exception set", seen when SIGTERM reached robosuite's controller)."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return None


@contextmanager
def interrupt_on_signals(handler: Handler = raise_interrupt) -> Iterator[None]:
    """Run the block with `handler` on SIGINT and SIGTERM, then put the previous handlers back. An
    exception leaving the block after a signal came in it (the signal's KeyboardInterrupt, one
    wrapped in another error, or an error that followed it) leaves it as a KeyboardInterrupt, so a
    tool catches every interrupt with one `except` around the block.

    Only the main thread may set handlers: elsewhere (a tool's main called from a worker thread)
    the block runs under whatever is installed. A previous handler not set from Python (None) is
    restored as the default.
    """
    main = threading.current_thread() is threading.main_thread()
    received: list[int] = []  # the signals whose handler raised in this block

    def noted(signum: int, frame: FrameType | None) -> object:
        received.append(signum)
        kept = handler(signum, frame)
        received.pop()  # handled without an interrupt (a tool's graceful stop): no error is its doing
        return kept

    if main and _depth[0] == 0:
        _undelivered.clear()  # a signal noted before (caught outside any block) is no part of this work
    previous = {s: signal.signal(s, noted) for s in SIGNALS} if main else {}
    _depth[0] += main
    try:
        yield
        raise_pending()  # a signal that came in the block, but whose interrupt a callback dropped
    except (KeyboardInterrupt, Exception) as exc:
        interrupt = interrupt_in(exc)
        if interrupt is None and not received:
            raise
        if interrupt is None:
            # A signal came in the block but what leaves it is another error: the interrupt was raised
            # inside a C library that turned it (or the EINTR it caused) into its own error, or it was
            # dropped by a callback before the work failed on. The signal is what stopped the tool.
            _undelivered.clear()
            raise KeyboardInterrupt(signal.Signals(received[-1]).name) from exc
        _undelivered.clear()  # it reached the block: the tool acts on it now
        # A C extension that checks for signals itself raises a KeyboardInterrupt of its own, without
        # the signal's name (Ray's ray.wait, seen with SIGTERM): name the signal that came
        args = (signal.Signals(received[-1]).name,) if received and signal_of(interrupt) != received[-1] \
            else interrupt.args
        if exc is interrupt and args == interrupt.args:
            raise
        raise KeyboardInterrupt(*args) from exc
    finally:
        _depth[0] -= main
        for s, old in previous.items():
            signal.signal(s, old if old is not None else signal.SIG_DFL)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for a short block that must not be cut in two, then act on the
    first that came, with the handlers of before, once the block is done.

    What it is for: starting a child process and taking note of it. A KeyboardInterrupt raised
    inside `subprocess.Popen`, after the fork but before the Popen object is returned, leaves a
    child that the caller never learns of and so never stops (seen in fdq-evaluate --processes).
    Blocking the signals with `pthread_sigmask` would not do: a child inherits the mask.
    Outside the main thread the block runs as it is, as `interrupt_on_signals` does.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: caught.append(signum)) for s in SIGNALS}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old if old is not None else signal.SIG_DFL)
    if caught:
        signal.raise_signal(caught[0])  # the previous handler runs now, as if the signal came just now
