"""Atomic outputs: complete or absent, and with the permissions a plain open() gives (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from fdq_core.atomic import atomic_path, atomic_write_text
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
