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
