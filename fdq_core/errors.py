"""The one base of fdq's expected, user-facing failures.

Every exception class fdq defines derives from `FdqError`, so a tool can catch all of them in one
`except FdqError as err:`, print the one-line message (each names what is wrong and what to do)
and exit 2, while programming errors (a TypeError, a KeyError, an assertion) still raise with
their traceback. Classes keep their other standard bases (`class TaskSpecError(FdqError,
ValueError)`), so existing `except ValueError` / `except RuntimeError` sites keep working.
test/project/test_errors.py checks that every exception class in fdq_core and fdq_ros has this base.
"""

from __future__ import annotations

from collections.abc import Callable


class FdqError(Exception):
    """An expected failure with a message meant for the user (bad input, unusable file, a run
    that could not finish), as opposed to a bug."""


EXIT_ERROR = 2  # the exit status of every expected failure (bad input, unusable file, a run that could not finish)
# what a tool reports as one line besides FdqError: a bad value (ValueError, also raised by the config
# dataclasses' own checks) and a file that cannot be read or written (OSError: missing, not permitted, full)
EXPECTED = (ValueError, OSError)


def error_exit(prog: str, exc: BaseException) -> int:
    """The one exit of an expected failure: `prog: error: <message>` on stderr, no traceback; returns the
    exit status (EXIT_ERROR)."""
    import sys

    print(f"{prog}: error: {exc}", file=sys.stderr)
    return EXIT_ERROR


def run_tool(prog: str, body: Callable[[], int], kept: str | Callable[[], str] = "nothing written",
             expected: tuple[type[BaseException], ...] = EXPECTED,
             interrupts: tuple[type[BaseException], ...] = (KeyboardInterrupt,)) -> int:
    """A tool's `main`: run `body` (which returns the exit status) and turn what it raises into the
    exit every tool shares. FdqError and `expected` give error_exit's one line and status 2; an
    interrupt (the shutdown rule, fdq_core.shutdown) gives `prog: interrupted (SIGTERM); <kept>` and
    130 / 143, `kept` saying what is on disk (a callable: asked at that moment). Anything else is a
    bug and keeps its traceback."""
    from fdq_core.shutdown import interrupt_on_signals, interrupted

    try:
        with interrupt_on_signals():  # the rule holds from the tool's first step to its last, not only in its blocks
            return body()
    except interrupts as exc:
        return interrupted(prog, exc, kept() if callable(kept) else kept)
    except (FdqError,) + expected as exc:
        return error_exit(prog, exc)
