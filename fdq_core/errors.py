"""The one base of fdq's expected, user-facing failures.

Every exception class fdq defines derives from `FdqError`, so a tool can catch all of them in one
`except FdqError as err:`, print the one-line message (each names what is wrong and what to do)
and exit 2, while programming errors (a TypeError, a KeyError, an assertion) still raise with
their traceback. Classes keep their other standard bases (`class TaskSpecError(FdqError,
ValueError)`), so existing `except ValueError` / `except RuntimeError` sites keep working.
test/test_errors.py checks that every exception class in fdq_core and fdq_ros has this base.
"""

from __future__ import annotations


class FdqError(Exception):
    """An expected failure with a message meant for the user (bad input, unusable file, a run
    that could not finish), as opposed to a bug."""
