"""Atomic outputs: complete or absent, and with the permissions a plain open() gives (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from fdq_core.atomic import atomic_dir, atomic_path, atomic_write_text
from fdq_core.data import TransitionDataset
from fdq_core.data.hdf5 import read_hdf5, write_hdf5


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_outputs_follow_the_umask(tmp_path: Path, umask_027) -> None:
    n = 10
    ds = TransitionDataset(np.zeros((n, 2)), np.zeros((n, 1)), np.zeros(n), np.zeros((n, 2)), np.zeros(n, bool),
                           np.zeros(n, bool))
    path = write_hdf5(tmp_path / "d.hdf5", ds)
    assert _mode(path) == 0o640
    assert len(read_hdf5(path)) == n
    assert _mode(atomic_write_text(tmp_path / "a.txt", "x")) == 0o640


def test_failure_leaves_the_old_file_and_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_an_interrupted_write_leaves_no_folder_it_made(tmp_path: Path) -> None:
    for writer in (atomic_path, atomic_dir):
        with pytest.raises(KeyboardInterrupt), writer(tmp_path / "new" / "deeper" / "out") as tmp:
            assert tmp.parent.exists()
            raise KeyboardInterrupt("SIGTERM")
        assert list(tmp_path.iterdir()) == [], writer.__name__
    (tmp_path / "kept").mkdir()  # a folder that was there before stays, and so does a finished output
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "kept" / "out"):
        raise KeyboardInterrupt("SIGINT")
    with atomic_dir(tmp_path / "made" / "bag") as tmp:
        tmp.mkdir()
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == ["kept", "made", "made/bag"]


def test_stale_temp_leftovers_are_removed_live_ones_kept(tmp_path):
    """A killed writer leaves `.NAME.PID.RANDOM.partial`; the next write of NAME removes it (its
    process is gone), keeps a live process's, and never touches another target's."""
    import subprocess
    import sys

    from fdq_core.atomic import atomic_dir, temp_beside

    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True).stdout)
    (tmp_path / f".bag.{dead}.abcd1234.partial").mkdir()  # atomic_dir's stage of a killed collector
    (tmp_path / f".bag.{dead}.abcd1234.partial" / "bag").mkdir()
    (tmp_path / ".bag.zz_99xyz.partial").write_text("")  # written before temp names had the pid
    live = tmp_path / f".bag.{os.getpid()}.live1234.partial"
    live.mkdir()
    other = tmp_path / f".bag2.{dead}.abcd1234.partial"
    other.write_text("")
    with atomic_dir(tmp_path / "bag") as stage:
        assert stage.parent.name.startswith(f".bag.{os.getpid()}.")
        stage.mkdir()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["bag", live.name, other.name])
    tmp = temp_beside(tmp_path / "bag2", suffix=".partial")
    assert not other.exists() and tmp.name.startswith(f".bag2.{os.getpid()}.")


@pytest.mark.parametrize("make", ["path", "dir", "dataset"])
def test_a_signal_while_the_temp_is_made_leaves_no_temp(tmp_path: Path, make: str,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The temp file exists before the name that owns it does: a signal in between (here, the moment it
    is created) must not leave it behind. It is held back until the temp is owned, then acts."""
    import signal

    from fdq_core import atomic
    from fdq_core.data.hdf5 import DatasetWriter
    from fdq_core.shutdown import interrupt_on_signals

    for name in ("mkstemp", "mkdtemp"):
        made = getattr(atomic.tempfile, name)

        def signalled(*args, _made=made, **kwargs):
            created = _made(*args, **kwargs)
            signal.raise_signal(signal.SIGTERM)
            return created

        monkeypatch.setattr(atomic.tempfile, name, signalled)
    target = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt), interrupt_on_signals():
        if make == "path":
            with atomic.atomic_path(target) as tmp:
                tmp.write_text("complete")
        elif make == "dir":
            with atomic.atomic_dir(target) as tmp:
                tmp.mkdir()
        else:
            with DatasetWriter(target, 2, 1):
                pass
    assert list(tmp_path.iterdir()) == [], "a temp file was left behind"


def test_a_dataset_writer_dropped_unfinished_takes_its_temp_file(tmp_path: Path) -> None:
    import gc

    from fdq_core.data.hdf5 import DatasetWriter

    writer = DatasetWriter(tmp_path / "data.hdf5", 2, 1)
    assert len(list(tmp_path.iterdir())) == 1
    del writer
    gc.collect()
    assert list(tmp_path.iterdir()) == []
