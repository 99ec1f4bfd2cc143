"""Find the bags behind the paths a user gives: rosbag2 directories, bare .mcap/.db3 files, folders.

Kept apart from reading so that "which files are we converting?" is answered (and reported) before any
message is decoded, and so that a bad path fails with a message that says what was expected.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

from fdq_core.errors import FdqError

STORAGE_SUFFIXES: dict[str, str] = {".mcap": "mcap", ".db3": "sqlite3"}
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when present: 10x faster


class BagInputError(FdqError):
    """A path does not name a readable bag."""


@dataclass(frozen=True)
class BagInput:
    """One bag to read: a rosbag2 directory (with metadata.yaml) or a bare storage file."""

    path: Path
    storage: str  # "mcap" or "sqlite3"
    has_metadata: bool
    files: tuple[Path, ...]  # the storage files, in order (what the hash covers)

    @property
    def label(self) -> str:
        return str(self.path)


def _storage_files(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.is_file() and p.suffix in STORAGE_SUFFIXES)


def _from_directory_with_metadata(directory: Path) -> BagInput:
    meta_path = directory / "metadata.yaml"
    try:
        meta = yaml.load(meta_path.read_text(), Loader=_YAML_LOADER)["rosbag2_bagfile_information"]
        storage = str(meta["storage_identifier"])
        names = [Path(x).name for x in meta["relative_file_paths"]]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagInputError(
            f"{meta_path}: unreadable rosbag2 metadata ({err!r}); delete or fix it to read the "
            f"storage file(s) in {directory} directly"
        ) from None
    files = [directory / n for n in names]
    if missing := [str(f) for f in files if not f.exists()]:
        raise BagInputError(
            f"{directory}: metadata.yaml lists storage files that are missing: {missing}; "
            "restore them, or remove metadata.yaml to read the files that are there"
        )
    if storage not in STORAGE_SUFFIXES.values():
        raise BagInputError(f"{directory}: unsupported storage {storage!r} (mcap or sqlite3)")
    return BagInput(directory, storage, True, tuple(files))


def _bare(file: Path) -> BagInput:
    return BagInput(file, STORAGE_SUFFIXES[file.suffix], False, (file,))


def _without_metadata(directory: Path, files: list[Path]) -> list[BagInput]:
    """Storage files in a directory without metadata.yaml. rosbag2 names a split recording's files
    `<directory name>_<N>` (a recorder killed before writing metadata.yaml leaves them so): those are
    one bag, its files in N's order (not name order: _10 after _9). Any other file is a bag of its own."""
    split = re.compile(rf"{re.escape(directory.name)}_(\d+)")
    numbered = {f: int(m.group(1)) for f in files if (m := split.fullmatch(f.stem))}
    suffixes = {f.suffix for f in numbered}
    if len(numbered) < 2 or len(suffixes) > 1:
        return [_bare(f) for f in files]
    parts = tuple(sorted(numbered, key=numbered.__getitem__))
    split_bag = BagInput(directory, STORAGE_SUFFIXES[parts[0].suffix], False, parts)
    return [split_bag] + [_bare(f) for f in files if f not in numbered]


def _resolve_one(path: Path) -> list[BagInput]:
    if not path.exists():
        where = f" (relative to the working directory {Path.cwd()}: run from the folder the path is relative to, " \
            "or give an absolute path)" if not path.is_absolute() else ""
        raise BagInputError(f"{path}: no such file or directory{where}")
    if path.is_file():
        if path.suffix not in STORAGE_SUFFIXES:
            raise BagInputError(
                f"{path}: not a bag (expected a rosbag2 directory, a .mcap or a .db3 file)"
            )
        return [_bare(path)]
    if (path / "metadata.yaml").exists():
        return [_from_directory_with_metadata(path)]
    if files := _storage_files(path):
        # A rosbag2 directory that lost its metadata.yaml, or a folder of bare files.
        return _without_metadata(path, files)
    found: list[BagInput] = []
    for sub in sorted(p for p in path.iterdir() if p.is_dir()):
        if (sub / "metadata.yaml").exists():
            found.append(_from_directory_with_metadata(sub))
        else:
            found.extend(_without_metadata(sub, _storage_files(sub)))
    if not found:
        raise BagInputError(
            f"{path}: no bag found (expected metadata.yaml with .mcap/.db3 files, bare .mcap/.db3 "
            "files, or sub-directories holding bags)"
        )
    return found


def resolve_bags(paths: Sequence[str | Path]) -> list[BagInput]:
    """Expand user paths into bags, in a stable order, each named once."""
    if not paths:
        raise BagInputError("no bag given")
    seen: set[Path] = set()
    bags: list[BagInput] = []
    for raw in paths:
        for bag in _resolve_one(Path(raw)):
            key = bag.path.resolve()
            if key not in seen:
                seen.add(key)
                bags.append(bag)
    return bags


def sha256_files(files: Iterable[Path], chunk_size: int = 1 << 20) -> str:
    """One digest over the storage files' bytes, so a dataset names exactly the data it came from."""
    digest = hashlib.sha256()
    for file in files:
        with file.open("rb") as stream:
            while block := stream.read(chunk_size):
                digest.update(block)
    return digest.hexdigest()
