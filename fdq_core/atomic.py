"""Atomic file output: write beside the target, then rename, so a reader (or a crash) never sees a
half-written file. The one place that makes such temp files, so every output gets the same
permissions a plain `open(path, "w")` would give (mkstemp's own are owner-only)."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _umask() -> int:
    try:  # Linux: read it without the set-and-restore race of os.umask
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


def temp_beside(path: str | os.PathLike, suffix: str = ".tmp") -> Path:
    """An empty temp file in `path`'s folder (created if missing), hidden by a leading dot."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Give `tmp` ordinary permissions and rename it onto `path`."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)
    return Path(path)


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """`with atomic_path(p) as tmp: write(tmp)` -> `p` appears complete, or not at all on error."""
    tmp = temp_beside(path, suffix)
    try:
        yield tmp
        publish(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """`with atomic_dir(d) as tmp: write into tmp` -> directory `d` appears complete, or not at all.
    `tmp` is named like `d` inside a hidden `.<name>.*.partial` folder beside it (for tools such as
    rosbags' writer that insist on creating the directory themselves: `tmp` does not exist yet)."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists already: choose another path or delete it")
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        yield stage / path.name
        os.replace(stage / path.name, path)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)
