"""The one shutdown rule (fdq_core.shutdown): SIGINT and SIGTERM raise KeyboardInterrupt naming the
signal, only inside the block, and a tool exits 128 + the signal's number; every tool stopped with
SIGTERM says so in one line, with no traceback and no temp file or empty folder left behind.

fdq-train, fdq-convert and fdq-evaluate have their own signal tests (test_training.py,
test_integrity_bags.py, test_evaluate.py); this file holds the rule and the other tools."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from fdq_core.shutdown import (
    exit_status,
    interrupt_on_signals,
    interrupted,
    raise_interrupt,
    signal_of,
    signals_deferred,
)
from fdq_ros.nodes.runtime import child_env
from helpers import blocking_bag, wait_blocked_opening, wait_for_reader

# -- the module ------------------------------------------------------------------------------------


def test_the_status_is_128_plus_the_signal() -> None:
    assert exit_status(signal.SIGINT) == 130 and exit_status(signal.SIGTERM) == 143
    with pytest.raises(KeyboardInterrupt) as caught:
        raise_interrupt(signal.SIGTERM, None)
    assert caught.value.args == ("SIGTERM",) and signal_of(caught.value) is signal.SIGTERM
    assert exit_status(caught.value) == 143
    # Python's own Ctrl-C handler raises a bare KeyboardInterrupt; anything else that stops a tool from
    # outside (rclpy's ExternalShutdownException) counts as SIGINT too
    assert exit_status(KeyboardInterrupt()) == 130 and exit_status(RuntimeError("SIGTERM")) == 130
    assert exit_status(KeyboardInterrupt("not a signal")) == 130


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_both_signals_raise_inside_the_block_and_the_old_handlers_come_back(signum: int) -> None:
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        assert signal.getsignal(signal.SIGTERM) not in (before[signal.SIGTERM], signal.SIG_DFL)
        signal.raise_signal(signum)  # runs the handler before it returns
    assert signal_of(caught.value) == signum
    assert {s: signal.getsignal(s) for s in before} == before


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_in_a_deferred_block_interrupts_only_once_the_block_is_done(signum: int) -> None:
    """What starting a child needs: the block runs to its end, then the first signal acts."""
    done = []
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        with signals_deferred():
            signal.raise_signal(signum)
            signal.raise_signal(signal.SIGINT)  # a second one while held back is the same stop
            done.append("block")
        done.append("after")  # never reached: the held signal raised at the block's end
    assert done == ["block"] and signal_of(caught.value) == signum
    assert {s: signal.getsignal(s) for s in before} == before  # both blocks put theirs back


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupt_a_callback_dropped_still_stops_the_block_and_publishes_nothing(
        tmp_path: Path, signum: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """A signal whose handler runs inside a callback Python calls for itself (here a weakref finaliser;
    in fdq-convert a WeakValueDictionary's) has its KeyboardInterrupt printed as "Exception ignored"
    and dropped. The work runs on, but nothing is published and the block still ends interrupted."""
    import weakref

    from fdq_core.atomic import atomic_path

    class Held:
        pass

    dropped: list[type] = []  # what Python reports as "Exception ignored in ..."
    monkeypatch.setattr(sys, "unraisablehook", lambda report: dropped.append(report.exc_type))
    target = tmp_path / "out.txt"
    after = []
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        held = Held()
        weakref.finalize(held, signal.raise_signal, signum)
        del held  # the finaliser runs the handler; Python drops its KeyboardInterrupt
        after.append("ran on")
        with atomic_path(target) as tmp:
            tmp.write_text("complete")
        after.append("published")
    assert after == ["ran on"] and signal_of(caught.value) == signum
    assert list(tmp_path.iterdir()) == [], "an output was published after a signal"
    assert dropped == [KeyboardInterrupt]  # the case this is about: Python dropped the handler's interrupt
    with interrupt_on_signals():  # the next block starts clean
        pass


def test_a_deferred_block_without_a_signal_changes_nothing() -> None:
    with interrupt_on_signals():
        installed = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        with signals_deferred():
            pass
        assert {s: signal.getsignal(s) for s in installed} == installed


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_extensions_own_bare_interrupt_leaves_the_block_naming_the_signal(signum: int) -> None:
    """Ray's ray.wait checks for signals in C++ and raises a KeyboardInterrupt of its own, without the
    name our handler gave: the block still says which signal stopped it (SIGTERM: exit 143)."""
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        try:
            signal.raise_signal(signum)
        except KeyboardInterrupt:
            raise KeyboardInterrupt from None  # what the extension raises instead
    assert signal_of(caught.value) == signum
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        raise KeyboardInterrupt  # no signal came: Python's own Ctrl-C stays SIGINT
    assert signal_of(caught.value) == signal.SIGINT


def test_an_interrupt_a_c_extension_wrapped_leaves_the_block_as_an_interrupt() -> None:
    """numba turns an exception raised in a callback into SystemError "returned a result with an
    exception set" (seen when SIGTERM reached robosuite's controller during fdq-collect)."""
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        try:
            raise_interrupt(signal.SIGTERM, None)
        except KeyboardInterrupt as exc:
            raise SystemError("returned a result with an exception set") from exc
    assert signal_of(caught.value) is signal.SIGTERM and isinstance(caught.value.__cause__, SystemError)
    with pytest.raises(ValueError, match="not an interrupt"), interrupt_on_signals():
        raise ValueError("not an interrupt")


def test_an_error_that_follows_a_signal_leaves_the_block_as_its_interrupt() -> None:
    """A C library that meets the signal's EINTR, or runs the handler inside itself, raises an error of
    its own with no interrupt in its chain (h5py opening a file: "Illegal seek"); the signal is still
    what stopped the tool. An error with no signal before it stays itself."""
    with pytest.raises(KeyboardInterrupt) as caught, interrupt_on_signals():
        try:
            signal.raise_signal(signal.SIGTERM)
        except KeyboardInterrupt:
            pass  # the library swallowed it ...
        raise OSError(29, "Illegal seek")  # ... and failed on
    assert signal_of(caught.value) is signal.SIGTERM and isinstance(caught.value.__cause__, OSError)
    with pytest.raises(OSError, match="Illegal seek"), interrupt_on_signals():
        raise OSError(29, "Illegal seek")


def test_an_error_after_a_graceful_stop_stays_the_error() -> None:
    """A tool's own handler that stops it gracefully (fdq-train saves a checkpoint) raised nothing: a
    failure after it (the disk full while saving) is reported as what it is."""
    seen: list[int] = []
    with pytest.raises(OSError, match="No space"), interrupt_on_signals(lambda signum, _frame: seen.append(signum)):
        signal.raise_signal(signal.SIGTERM)
        raise OSError(28, "No space left on device")
    assert seen == [signal.SIGTERM]


def test_every_tool_is_under_the_rule_from_its_first_step(capsys: pytest.CaptureFixture[str]) -> None:
    """run_tool holds the rule around the whole body, so a signal between a tool's own blocks (fdq-study
    between reading its datasets and starting its runs) stops it in one line, not at the default action."""
    from fdq_core.errors import run_tool

    outside: list[int] = []  # what reaches the handler around the tool: nothing, if the tool has its own
    with interrupt_on_signals(lambda signum, _frame: outside.append(signum)):
        assert run_tool("fdq-x", lambda: int(bool(signal.raise_signal(signal.SIGTERM)))) == 143
    assert capsys.readouterr().err == "fdq-x: interrupted (SIGTERM); nothing written\n" and outside == []


def test_a_handler_of_the_tools_own_is_installed_for_both() -> None:
    seen: list[int] = []
    with interrupt_on_signals(lambda signum, _frame: seen.append(signum)):
        signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGINT)
    assert sorted(seen) == [signal.SIGINT, signal.SIGTERM]


def test_outside_the_main_thread_nothing_is_installed() -> None:
    before = signal.getsignal(signal.SIGTERM)
    errors: list[BaseException] = []

    def body() -> None:
        try:
            with interrupt_on_signals():
                assert signal.getsignal(signal.SIGTERM) is before
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert errors == []


def test_interrupted_prints_the_rules_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert interrupted("fdq-x", KeyboardInterrupt("SIGTERM"), "nothing written") == 143
    captured = capsys.readouterr()
    assert captured.err == "fdq-x: interrupted (SIGTERM); nothing written\n" and captured.out == ""


# -- the tools -------------------------------------------------------------------------------------


def _leftovers(root: Path) -> list[str]:
    """Hidden temp files and folders (fdq_core.atomic's `.NAME.PID.*`) anywhere under root."""
    return [str(p.relative_to(root)) for p in root.rglob(".*")]


def _tool(tmp_path: Path, tool: str) -> tuple[list[str], Path, Path | None, Path]:
    """(command, its output, the FIFO it blocks on or None, the folder to check) of a tool set up to
    be held mid-run: reading a FIFO bag or dataset, or (fdq-collect) with its staged bag made."""
    work = tmp_path / "work"
    work.mkdir()
    if tool == "collect":
        out = work / "bag"
        return (["-m", "fdq_ros.tools.collect", "--task", "lift", "--episodes-per-level", "1000", "--out", str(out),
                 "--quiet", "--json", str(work / "collect.json")], out, None, work)
    if tool == "study":
        fifo = tmp_path / "dataset.hdf5"
        os.mkfifo(fifo)
        out = work / "sweep"
        return (["-m", "fdq_experiments.study", "run", "--dataset", f"sparse={fifo}", "--algos", "td3_bc", "--rates",
                 "0", "--fractions", "1", "--seeds", "0,1", "--workers", "2", "--steps", "10", "--out", str(out)],
                out, fifo, work)
    bag = blocking_bag(tmp_path)
    fifo = bag / "blocking.mcap"
    if tool == "inspect":
        out = work / "draft.yaml"
        return (["-m", "fdq_ros.convert.inspect", str(bag), "--spec-out", str(out), "--json", str(work / "s.json")],
                out, fifo, work)
    out = work / "main"  # the main job, held in its conversion
    return (["-m", "fdq_experiments.main_job", "--bags", str(bag), "--steps", "10", "--no-progress", "--out", str(out)],
            out, fifo, work)


@pytest.mark.parametrize("tool", ["inspect", "collect", "main_job", "study"])
def test_sigterm_stops_every_tool_in_one_line_and_leaves_nothing(tmp_path: Path, tool: str) -> None:
    command, out, fifo, work = _tool(tmp_path, tool)
    env = {**child_env(), "RCUTILS_LOGGING_USE_STDOUT": "1"}  # the nodes' INFO lines at start are not the tool's word
    proc = subprocess.Popen([sys.executable, *command], env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    writer_fd = None
    try:
        if tool == "study":  # h5py fails on a FIFO as soon as it is open: hold the study in its open
            wait_blocked_opening(proc, f"fdq {tool}")
        elif fifo is not None:
            writer_fd = wait_for_reader(proc, fifo, f"fdq {tool}")
        else:  # collect: its bag is staged in a hidden folder beside --out, the nodes are being made
            import time

            deadline = time.monotonic() + 120
            while not _leftovers(work):
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, "fdq-collect never staged its bag"
                time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if writer_fd is not None:
            os.close(writer_fd)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = stderr.strip().splitlines()
    assert proc.returncode == 143, stderr
    assert len(lines) == 1 and "interrupted (SIGTERM); " in lines[0] and "Traceback" not in stderr, stderr
    assert not out.exists() and _leftovers(work) == [], "an interrupted tool left something behind"
    assert list(work.iterdir()) == [], "an empty output folder was left"
