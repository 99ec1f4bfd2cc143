"""Atomic file output: write beside the target, then rename, so a reader (or a crash) never sees a
half-written file. The one place that makes such temp files, so every output gets the same
permissions a plain `open(path, "w")` would give (mkstemp's own are owner-only).

Temp names are `.NAME.PID.RANDOM SUFFIX` (hidden, beside the target, with the writer's process
id). A process killed before it could clean up (SIGKILL, power loss) leaves one behind; the next
write of the same target removes those whose process is gone (`remove_stale`), so leftovers do not
pile up, while a temp file of a live writer (another process converting to the same path) is kept.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fdq_core.errors import FdqError
from fdq_core.shutdown import raise_pending, signals_deferred


def _umask() -> int:
    try:  # Linux: read it without the set-and-restore race of os.umask
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


_RANDOM = r"[a-z0-9_]{8}"  # tempfile's random part


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale(path: str | os.PathLike, suffix: str) -> list[Path]:
    """Remove the temp files/folders `.NAME.PID.RANDOM SUFFIX` of target `path` whose process is
    gone, and those named `.NAME.RANDOM SUFFIX` (written before temp names carried the pid);
    returns what was removed."""
    path = Path(path)
    pattern = re.compile(rf"\.{re.escape(path.name)}\.(?:(\d+)\.)?{_RANDOM}{re.escape(suffix)}")
    removed = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return []
    for entry in entries:
        match = pattern.fullmatch(entry.name)
        if match is None or (match[1] is not None and _alive(int(match[1]))):
            continue
        stale = Path(entry.path)
        if entry.is_dir(follow_symlinks=False):
            shutil.rmtree(stale, ignore_errors=True)
        else:
            stale.unlink(missing_ok=True)
        removed.append(stale)
    return removed


def _make_parents(folder: Path) -> list[Path]:
    """mkdir -p `folder`; the folders it created, deepest first (to remove again if the write fails)."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    for made in reversed(missing):
        made.mkdir(exist_ok=True)
    return missing


def _remove_empty(folders: list[Path]) -> None:
    """A failed or interrupted write leaves no empty folder it made."""
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:  # not empty (another writer), or gone
            return


def temp_beside(path: str | os.PathLike, suffix: str = ".tmp") -> Path:
    """An empty temp file in `path`'s folder (created if missing), hidden by a leading dot; stale
    temp files of the same target and suffix are removed first. Call it inside `signals_deferred`,
    assigning to a name the caller's `finally` removes: an interrupt between its creation and that
    assignment would leave it behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path, suffix)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Give `tmp` ordinary permissions and rename it onto `path`; never after a signal asked the tool
    to stop (fdq_core.shutdown.raise_pending), even one whose interrupt a callback dropped."""
    raise_pending()
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)
    return Path(path)


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """`with atomic_path(p) as tmp: write(tmp)` -> `p` appears complete, or not at all on error
    (nor the folders made for it)."""
    made: list[Path] = []
    tmp: Path | None = None
    try:
        with signals_deferred():  # made and held in one step: an interrupt cannot leave them unowned
            made = _make_parents(Path(path).parent)
            tmp = temp_beside(path, suffix)
        yield tmp
        publish(tmp, path)
        made = []
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        _remove_empty(made)


@contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """`with atomic_dir(d) as tmp: write into tmp` -> directory `d` appears complete, or not at all.
    `tmp` is named like `d` inside a hidden `.<name>.*.partial` folder beside it (for tools such as
    rosbags' writer that insist on creating the directory themselves: `tmp` does not exist yet). A
    failed or interrupted write leaves no empty folder it made."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists already: choose another path or delete it")
    made: list[Path] = []
    stage: Path | None = None
    try:
        with signals_deferred():  # made and held in one step: an interrupt cannot leave them unowned
            made = _make_parents(path.parent)
            remove_stale(path, ".partial")
            stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".partial", dir=path.parent))
        yield stage / path.name
        raise_pending()
        os.replace(stage / path.name, path)
        made = []
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
        _remove_empty(made)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


class RunDirBusyError(FdqError, RuntimeError):
    """Another process is training in the same run directory."""


@contextmanager
def hold_run_dir(folder: str | os.PathLike) -> Iterator[Path]:
    """An exclusive claim on a run directory for as long as one process trains in it: two processes
    resuming one checkpoint would each overwrite the other's metrics and checkpoints. The claim is an
    flock on `.lock` inside it (so a killed process never leaves it held), removed when released; a
    claim on a file that was removed meanwhile is taken again on the new one."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ".lock"
    while True:
        handle = open(path, "a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise RunDirBusyError(f"{folder}: another process is training in this run directory; wait for it "
                                  "to end or stop it, or use another output directory") from None
        try:
            if os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        handle.close()  # its holder removed it between our open and flock
    try:
        yield folder
    finally:
        path.unlink(missing_ok=True)
        handle.close()
