"""Dataset files: our HDF5 (D4RL keys + self-describing attributes), written by the one
`DatasetWriter` (block by block, atomically), and robomimic's layout (read).

Layout: one row per transition in the root datasets `observations`, `actions`, `rewards`,
`next_observations` (float32), `terminals`, `timeouts` (bool), plus any extra per-transition columns
a writer declares (the converter's `episode_ids`, `stamps_ns`), chunked by `BLOCK` rows and
compressed with `COMPRESSION`. Root attributes: what the caller gives, plus `fdq_format_version`,
`obs_dim`, `act_dim`, `num_transitions`; encoded by `encode_attr`.

Integrity: `content_sha256` (JSON) holds one SHA-256 per column, over its bytes as stored
(little-endian, computed block by block while writing, so it costs no second pass), and one over
the other attributes as stored. `read_hdf5` recomputes and refuses a file that does not match
(`DatasetIntegrityError`), so a damaged or edited file is named, never trained on. HDF5's own
checks do not cover this: gzip detects some damaged chunks, but not all bytes, and no attributes.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, cast

import h5py
import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from fdq_core.atomic import publish, temp_beside
from fdq_core.data.dataset import ARRAY_KEYS, DatasetError, TransitionDataset, refuse_non_finite
from fdq_core.errors import FdqError
from fdq_core.shutdown import signals_deferred

FORMAT_VERSION = 2  # 2: `content_sha256` is required (1: written before it was)
HASH_REQUIRED_FROM = 2
# Attributes stored as JSON text so any HDF5 tool shows them readably.
JSON_ATTRS = ("feature_names", "source_bags", "task_spec_dict", "extra", "content_sha256")
HASH_ATTR = "content_sha256"
NO_TIMEOUTS_ATTR = "d4rl_no_timeouts"  # set on a file read without `timeouts` (old D4RL v0 files): all taken False
ATTRS_HASH_KEY = "@attrs"  # the hash of the attributes, beside the columns' in HASH_ATTR
BLOCK = 4096  # rows per chunk: the writer writes whole chunks, each compressed once
# Measured on the converted Lift bags (63,126 transitions, obs 19, act 7, + episode_ids and
# stamps_ns: 12.75 MB raw), written in 4096-row blocks, CPU seconds: none 13.3 MB / 0.05 s,
# lzf + shuffle 9.4 MB / 0.26 s, gzip 1 9.4 MB / 0.57 s, gzip 1 + shuffle 8.6 MB / 0.52 s, gzip 4
# 9.4 MB / 0.75 s, gzip 4 + shuffle 8.4 MB / 0.57-0.81 s, gzip 9 + shuffle 8.3 MB / 2.9 s; reading
# back 0.1 s for any gzip. gzip and shuffle are built into libhdf5, so any HDF5 tool reads the
# files (lzf is h5py's own filter).
COMPRESSION: dict[str, Any] = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


class DatasetWriteError(FdqError):
    """The dataset file could not be written (disk, permissions, an attribute HDF5 refuses); nothing
    was published at the target path."""


class DatasetIntegrityError(DatasetError):
    """A dataset file's content does not match the hash stored in it: damaged, or changed after writing."""


def _column_bytes(array: np.ndarray) -> memoryview:
    """A column's bytes as hashed: little-endian, C order (as stored, on any machine)."""
    return np.ascontiguousarray(array.astype(array.dtype.newbyteorder("<"), copy=False)).data.cast("B")


def _attrs_digest(attrs: Mapping[str, Any]) -> str:
    """SHA-256 over the attributes as HDF5 returns them (the hash attribute itself excluded)."""
    digest = hashlib.sha256()
    for key in sorted(k for k in attrs if k != HASH_ATTR):
        value = attrs[key]
        if isinstance(value, str):
            data = b"s" + value.encode()
        elif isinstance(value, bytes):
            data = b"b" + value
        else:
            array = np.asarray(value)
            data = f"a{array.dtype.str}{array.shape}".encode() + bytes(_column_bytes(array))
        name = key.encode()
        digest.update(len(name).to_bytes(8, "little") + name + len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


def encode_attr(key: str, value: Any) -> Any:
    """The one attribute encoding: numbers, bools and plain strings as themselves; lists, dicts,
    tuples, None and the `JSON_ATTRS` as JSON text; a string that would read back as something
    else ('1', 'null', '"x"') as a JSON string, so `decode_attr` returns it unchanged."""
    if key in JSON_ATTRS or value is None or isinstance(value, (dict, list, tuple)):
        return json.dumps(value)
    if isinstance(value, str) and decode_attr(value) != value:
        return json.dumps(value)
    return value


def decode_attr(value: Any) -> Any:
    """Inverse of `encode_attr`; also reads the files written before it (the same rules, minus the
    quoting of JSON-looking strings)."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def decode_attrs(raw: Mapping[str, Any], path: str | os.PathLike) -> dict[str, Any]:
    """A file's attributes decoded (`decode_attr`; the content hash left out), a bytes value that is not
    UTF-8 text refused naming the file and the attribute, so the user knows which one to fix."""
    out = {}
    for key, value in raw.items():
        if key == HASH_ATTR:
            continue
        try:
            out[key] = decode_attr(value)
        except UnicodeDecodeError as e:
            raise DatasetError(f"{path}: attribute '{key}' holds bytes that are not UTF-8 text ({e}); store it as "
                               f"UTF-8 text or delete it (h5py: del f.attrs['{key}'])") from None
    return out


class DatasetWriter:
    """Write one dataset file block by block, so a caller never holds it all in memory, atomically:
    the file is built under a temporary name beside the target (`.NAME.*.partial`) and renamed onto
    it only by `commit()`; `abort()`, an error, or leaving the `with` block without committing
    removes it, so no half-written file ever looks complete.

        with DatasetWriter(path, obs_dim, act_dim) as writer:
            writer.append({"observations": ..., "actions": ..., ...})  # any number of rows, repeatedly
            writer.commit(attrs)

    Columns: the six D4RL keys, plus `extra`: name -> dtype (one scalar per transition) or
    (dtype, row shape), e.g. an online run's `next_physics` (the simulator state each reward was taken in).
    """

    def __init__(
        self, path: str | os.PathLike, obs_dim: int, act_dim: int,
        extra: Mapping[str, DTypeLike | tuple[DTypeLike, tuple[int, ...]]] | None = None, block: int = BLOCK,
    ) -> None:
        self.path = Path(path)
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.block = block
        self._shapes: dict[str, tuple[int, ...]] = {
            "observations": (obs_dim,), "actions": (act_dim,), "rewards": (),
            "next_observations": (obs_dim,), "terminals": (), "timeouts": (),
        }
        dtypes: dict[str, Any] = {k: np.float32 for k in ("observations", "actions", "rewards", "next_observations")}
        dtypes |= {"terminals": np.bool_, "timeouts": np.bool_}
        for key, kind in (extra or {}).items():  # a dtype (one scalar per row) or (dtype, row shape)
            dtype, shape = cast("tuple[Any, tuple[int, ...]]", kind) if isinstance(kind, tuple) else (kind, ())
            self._shapes[key] = tuple(int(n) for n in shape)
            dtypes[key] = dtype
        self._written = 0
        self._hashes = {key: hashlib.sha256() for key in self._shapes}  # of the rows written so far
        self._pending: list[dict[str, np.ndarray]] = []  # appended, not yet a whole block
        self._pending_rows = 0
        self._done = False
        self._file: h5py.File | None = None
        self.tmp_path: Path | None = None
        try:
            with signals_deferred():  # made and held in one step: an interrupt cannot leave it unowned
                self.tmp_path = temp_beside(self.path, suffix=".partial")
            # No chunk cache: blocks are written whole, and HDF5's cache otherwise grows with the
            # file (measured: +25 MB RSS for 200k transitions; flat without it).
            self._file = h5py.File(self.tmp_path, "w", rdcc_nbytes=0)
            self._dsets = {
                key: self._file.create_dataset(
                    key, shape=(0, *shape), maxshape=(None, *shape), dtype=dtypes[key],
                    chunks=(block, *shape), **COMPRESSION,
                )
                for key, shape in self._shapes.items()
            }
        except BaseException as err:
            self.abort()
            if isinstance(err, OSError):
                raise DatasetWriteError(f"{self.path}: cannot create the output file ({err})") from None
            raise

    @property
    def count(self) -> int:
        """Transitions appended so far (written or still pending)."""
        return self._written + self._pending_rows

    def append(self, columns: Mapping[str, ArrayLike]) -> None:
        """Add rows: one array per column (all of them), the same number of rows in each.

        Raises DatasetError if a float column holds NaN/inf *as stored*: a float64 value beyond
        float32's range becomes inf in the cast, so finiteness is checked after it (a caller that
        drops such rows, like the converter, casts and checks first)."""
        if set(columns) != set(self._shapes):
            raise ValueError(f"columns {sorted(columns)} differ from the writer's {sorted(self._shapes)}")
        arrays = {}
        for key, shape in self._shapes.items():
            dtype = self._dsets[key].dtype
            with np.errstate(over="ignore"):  # overflow to inf is refused just below
                array = np.asarray(columns[key], dtype=dtype)
            if array.shape[1:] != shape:
                raise ValueError(f"'{key}' has rows of shape {array.shape[1:]}, expected {shape}")
            if dtype.kind == "f" and not (finite := np.isfinite(array)).all():
                bad = np.flatnonzero(~finite.reshape(len(array), -1).all(axis=1))
                raise DatasetError(
                    f"{self.path}: '{key}' would store {int((~finite).sum())} NaN/inf values as {dtype} "
                    f"in {len(bad)} rows (first at appended row {int(bad[0])}); drop or repair them first"
                )
            arrays[key] = array
        rows = {len(a) for a in arrays.values()}
        if len(rows) != 1:
            raise ValueError(f"columns have different row counts: { {k: len(a) for k, a in arrays.items()} }")
        n = rows.pop()
        if n:
            self._pending.append(arrays)
            self._pending_rows += n
            if self._pending_rows >= self.block:
                self._write(final=False)

    def _write(self, final: bool) -> None:
        """Write the pending rows in whole blocks (all of them if `final`), keep the remainder."""
        n = self._pending_rows if final else self._pending_rows // self.block * self.block
        if not n:
            return
        if len(self._pending) == 1:
            pending = self._pending[0]
        else:
            pending = {k: np.concatenate([p[k] for p in self._pending]) for k in self._shapes}
        try:
            for key, dset in self._dsets.items():
                rows = pending[key][:n]
                dset.resize(self._written + n, axis=0)
                dset[self._written :] = rows
                self._hashes[key].update(_column_bytes(rows))
        except OSError as err:
            self.abort()
            raise DatasetWriteError(f"{self.path}: writing failed ({err}); nothing was written") from None
        self._written += n
        rest = self._pending_rows - n
        self._pending = [{k: a[n:] for k, a in pending.items()}] if rest else []
        self._pending_rows = rest

    def commit(self, attrs: Mapping[str, Any]) -> Path:
        """Write the pending rows and the root attributes (`encode_attr`; the format's own ones
        win), close, and rename onto the target path."""
        try:
            self._write(final=True)
            own = {"fdq_format_version": FORMAT_VERSION, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                   "num_transitions": self._written}
            file, tmp = self._file, self.tmp_path
            if file is None or tmp is None:
                raise ValueError("the writer was aborted")
            for key, value in {**attrs, **own}.items():
                if key != HASH_ATTR:
                    file.attrs[key] = encode_attr(key, value)
            content = {key: h.hexdigest() for key, h in self._hashes.items()}
            content[ATTRS_HASH_KEY] = _attrs_digest(dict(file.attrs))  # as stored, read back
            file.attrs[HASH_ATTR] = encode_attr(HASH_ATTR, content)
            file.close()
            publish(tmp, self.path)
        except (OSError, ValueError, TypeError) as err:
            self.abort()
            raise DatasetWriteError(f"{self.path}: writing failed ({err}); nothing was written") from None
        self._done = True
        return self.path

    def abort(self) -> None:
        """Discard everything: close and remove the temporary file (a no-op after `commit`)."""
        if self._done:
            return
        self._done = True
        if self._file is not None:
            try:
                self._file.close()
            except Exception:  # noqa: BLE001 - closing a broken file is best effort
                pass
        if self.tmp_path is not None:
            self.tmp_path.unlink(missing_ok=True)

    def __del__(self) -> None:
        # A writer dropped unfinished (an interrupt between its creation and the caller's `with` or
        # `try`) takes its temp file with it.
        if not getattr(self, "_done", True):
            self.abort()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None,
    ) -> None:
        self.abort()


def write_hdf5(path: str | os.PathLike, dataset: TransitionDataset, attrs: dict[str, Any] | None = None,
               extra: Mapping[str, np.ndarray] | None = None) -> Path:
    """A whole dataset, through `DatasetWriter` (same layout, encoding and atomic publish);
    `attrs` add to (and override) `dataset.attrs`; `extra`: more columns, one row per transition."""
    extra = dict(extra or {})
    kinds = {key: (array.dtype, array.shape[1:]) for key, array in extra.items()}
    with DatasetWriter(path, dataset.obs_dim, dataset.act_dim, extra=kinds) as writer:
        writer.append({**{key: getattr(dataset, key) for key in ARRAY_KEYS}, **extra})
        return writer.commit({**dataset.attrs, **(attrs or {}), "feature_names": list(dataset.feature_names)})


def read_hdf5(path: str | os.PathLike) -> TransitionDataset:
    """Read our format, D4RL's (no next_observations: `_read_d4rl`) or robomimic's (its `data/demo_*` groups)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"dataset file not found: {path}")
    if path.is_dir():
        raise DatasetError(f"{path} is a folder, not an HDF5 file: give a dataset file, or a LeRobot, Minari or ExoRL "
                           "dataset folder")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        reason = " ".join(str(e).split())  # h5py's message spans lines: the error is one
        raise DatasetError(f"{path} is not a readable HDF5 file ({reason}); was it fully written?") from e
    try:
        with f:
            if "data" in f and isinstance(f["data"], h5py.Group) and "observations" not in f:
                return _read_robomimic(f, path)
            missing = [k for k in ARRAY_KEYS if k not in f]
            if missing == ["next_observations"]:
                return _read_d4rl(f, path)
            no_timeouts = missing == ["timeouts"]  # an old D4RL file (v0): episodes end only at its terminals
            if missing and not no_timeouts:
                raise DatasetError(
                    f"{path} lacks the D4RL key(s) {missing} (has {sorted(f.keys())}); "
                    "expected observations, actions, rewards, next_observations, terminals, timeouts"
                )
            arrays = {k: f[k][()] for k in ARRAY_KEYS if k in f}
            raw_attrs = dict(f.attrs)
            _verify_content(f, path, arrays, raw_attrs)  # a file whose hash names `timeouts` is refused here
    except (OSError, RuntimeError, KeyError, UnicodeDecodeError) as e:  # h5py on damaged chunks, heaps, headers
        raise DatasetIntegrityError(
            f"{path} is damaged: HDF5 cannot read it ({e}); convert the bags again or restore it from a copy"
        ) from None
    attrs = decode_attrs(raw_attrs, path)
    if no_timeouts:  # as d4rl.qlearning_dataset without timeouts (and without an env to count steps by)
        arrays["timeouts"] = np.zeros(np.asarray(arrays["terminals"]).reshape(-1).shape, bool)
        attrs[NO_TIMEOUTS_ATTR] = True
    feature_names = attrs.pop("feature_names", []) or []
    try:
        return TransitionDataset(**arrays, feature_names=list(feature_names), attrs=attrs)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def read_column(path: str | os.PathLike, key: str) -> np.ndarray | None:
    """One extra column of an HDF5 dataset file (None if it has none of that name: a robomimic or D4RL
    file, or ours without it), checked against the file's content hash as `read_hdf5` checks the others."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if key not in f or not isinstance(f[key], h5py.Dataset):
                return None
            column = f[key][()]
            stored = decode_attr(f.attrs[HASH_ATTR]) if HASH_ATTR in f.attrs else None
    except (OSError, RuntimeError, KeyError) as e:
        raise DatasetIntegrityError(f"{path} is damaged: HDF5 cannot read its column '{key}' ({e})") from None
    if isinstance(stored, dict) and stored.get(key) != hashlib.sha256(_column_bytes(column)).hexdigest():
        raise DatasetIntegrityError(f"{path} is damaged or was changed after it was written: column '{key}' does not "
                                    "match the content hash stored in the file; restore it from a copy")
    return column


def _verify_content(f: h5py.File, path: Path, loaded: Mapping[str, np.ndarray], attrs: Mapping[str, Any]) -> None:
    """Recompute `content_sha256` (columns already `loaded` from memory, the others streamed by
    block) and raise DatasetIntegrityError naming the first mismatch. Files written before the hash
    existed (format version 1, or no fdq version: D4RL's) carry none and are accepted as they are; a
    file of a version that requires it and lacks it was changed (a deleted attribute is no way back
    to the older rule)."""
    if HASH_ATTR not in attrs:
        try:
            version = int(decode_attr(attrs.get("fdq_format_version", 0)))
        except (TypeError, ValueError):
            version = HASH_REQUIRED_FROM  # an unreadable version: the strict rule
        if version >= HASH_REQUIRED_FROM:
            raise DatasetIntegrityError(
                f"{path} has no '{HASH_ATTR}' attribute, which its format version {version} requires: it was "
                "changed after it was written; convert the bags again or restore it from a copy")
        return
    damaged = (f"{path} is damaged or was changed after it was written: {{what}} does not match the "
               "content hash stored in the file; convert the bags again or restore it from a copy")
    try:
        stored = decode_attr(attrs[HASH_ATTR])
        expected = {str(k): str(v) for k, v in stored.items()}
    except (AttributeError, TypeError, ValueError):
        raise DatasetIntegrityError(damaged.format(what=f"its '{HASH_ATTR}' attribute")) from None
    if expected.get(ATTRS_HASH_KEY) != _attrs_digest(attrs):
        raise DatasetIntegrityError(damaged.format(what="its attributes (task spec, report, names ...)"))
    for key, hexdigest in expected.items():
        if key == ATTRS_HASH_KEY:
            continue
        if key not in f:
            raise DatasetIntegrityError(damaged.format(what=f"column '{key}' (missing)"))
        digest = hashlib.sha256()
        if key in loaded:
            digest.update(_column_bytes(loaded[key]))
        else:
            dset = f[key]
            for start in range(0, len(dset), BLOCK):
                digest.update(_column_bytes(dset[start : start + BLOCK]))
        if digest.hexdigest() != hexdigest:
            raise DatasetIntegrityError(damaged.format(what=f"column '{key}'"))


# robomimic's low-dim observation keys in the order its configs list them.
ROBOMIMIC_DEFAULT_OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")


def _read_robomimic(f: h5py.File, path: Path, obs_keys: Sequence[str] | None = None) -> TransitionDataset:
    """robomimic layout: data/demo_N/{obs/<key>, next_obs/<key>, actions, rewards, dones}."""
    demos = sorted((k for k in f["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
    if not demos:
        raise DatasetError(f"{path}: robomimic file has no data/demo_* groups")
    first = f["data"][demos[0]]
    keys = list(obs_keys or [k for k in ROBOMIMIC_DEFAULT_OBS_KEYS if k in first["obs"]])
    if not keys:
        raise DatasetError(
            f"{path}: none of the low-dim keys {ROBOMIMIC_DEFAULT_OBS_KEYS} in data/{demos[0]}/obs "
            f"(has {sorted(first['obs'].keys())})"
        )
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ARRAY_KEYS}
    failed = _failed_demos(f, demos)
    for name in demos:
        demo = f["data"][name]
        steps = _check_demo(demo, f"{path}: data/{name}", keys)
        obs = np.concatenate([demo["obs"][k][()].reshape(steps, -1) for k in keys], 1)
        nxt = np.concatenate([demo["next_obs"][k][()].reshape(steps, -1) for k in keys], 1)
        dones = demo["dones"][()].astype(bool)
        timeouts = np.zeros_like(dones)
        if name in failed and dones[-1]:  # done_mode 2's done at every demo's end: a failed one was cut short
            dones = dones.copy()
            dones[-1] = False
        if not dones[-1]:
            timeouts[-1] = True  # demo cut at its end without a task end: truncation
        parts["observations"].append(obs)
        parts["next_observations"].append(nxt)
        parts["actions"].append(demo["actions"][()])
        parts["rewards"].append(demo["rewards"][()])
        parts["terminals"].append(dones)
        parts["timeouts"].append(timeouts)
    feature_names = []
    for k in keys:
        width = int(np.prod(first["obs"][k].shape[1:]))
        feature_names += [f"{k}[{i}]" for i in range(width)]
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    attrs = {"source": str(path), "source_format": "robomimic", "robomimic_obs_keys": keys,
             "robomimic_failed_demos": len(failed)}
    try:
        return TransitionDataset(**arrays, feature_names=feature_names, attrs=attrs)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def _failed_demos(f: h5py.File, demos: Sequence[str]) -> set[str]:
    """The demos known to fail: those outside `mask/successful` (robomimic's filter key), or in
    `mask/failed`; without either, in a sparse-reward file (rewards 0 / 1, some demo rewarded), those
    never rewarded. Why: robomimic's done_mode 2 (its default) sets done at the end of every demo, so a
    failed demo's end would read as a task end (the success filter kept every demo)."""
    def names(key: str) -> set[str]:
        return {n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][key][()]}

    if "mask" in f and "successful" in f["mask"]:
        return set(demos) - names("successful")
    if "mask" in f and "failed" in f["mask"]:
        return names("failed") & set(demos)
    rewards = {name: f["data"][name]["rewards"][()] for name in demos if "rewards" in f["data"][name]}
    if len(rewards) != len(demos):
        return set()
    values = np.unique(np.concatenate([np.asarray(r, float).reshape(-1) for r in rewards.values()]))
    if not set(values.tolist()) <= {0.0, 1.0} or 1.0 not in values:
        return set()  # dense rewards, or none: success cannot be told from them
    return {name for name, r in rewards.items() if not np.any(np.asarray(r) == 1.0)}


ROBOMIMIC_NO_NEXT_OBS = (
    "{where} has no next_obs (written with robomimic's --exclude-next-obs?): fdq's algorithms need each step's "
    "next observation, as robomimic's own offline-RL algorithms (BCQ, CQL, IQL) do; write the file again with "
    "next_obs (robomimic's dataset_states_to_obs.py without --exclude-next-obs)")


def _check_demo(demo: h5py.Group, where: str, keys: Sequence[str]) -> int:
    """A demo's step count, after checking it has every group and key read and one row per step in each,
    so a file written without next_obs, or with a short key, is named by its demo in one line."""
    if "next_obs" not in demo:
        raise DatasetError(ROBOMIMIC_NO_NEXT_OBS.format(where=where))
    for group in ("obs", "next_obs"):
        if group not in demo or not isinstance(demo[group], h5py.Group):
            raise DatasetError(f"{where}/{group} is not a group of observation keys")
        absent = [k for k in keys if k not in demo[group]]
        if absent:
            raise DatasetError(f"{where}/{group} lacks {absent}")
    lacking = [k for k in ("actions", "rewards", "dones") if k not in demo]
    if lacking:
        raise DatasetError(f"{where} lacks {lacking}: a robomimic demo has obs, next_obs, actions, rewards and dones")
    first = f"obs/{keys[0]}"
    rows = {first: demo[first].shape[:1]} | {f"{g}/{k}": demo[g][k].shape[:1] for g in ("obs", "next_obs") for k in keys}
    rows |= {k: demo[k].shape[:1] for k in ("actions", "rewards", "dones")}
    steps = rows[first][0] if rows[first] else 0
    for key, shape in rows.items():
        if shape != (steps,):
            raise DatasetError(f"{where}: '{key}' has {shape[0] if shape else 0} rows but '{first}' has {steps}: "
                               "every key of a demo has one row per step")
    if steps == 0:
        raise DatasetError(f"{where} has no steps: drop the empty demo")
    return int(steps)


def _d4rl_columns(f: h5py.File, path: Path, n: int) -> dict[str, np.ndarray]:
    """actions, rewards, terminals, timeouts of a D4RL file, each checked to have one row per observation
    (before s' is derived from the rows, where a length mismatch would shift or break it)."""
    if n < 2:
        raise DatasetError(f"{path}: a D4RL file without next_observations needs at least 2 rows (s' is the "
                           f"next row's s); it has {n}")
    columns = {k: np.asarray(f[k][()]) for k in ("actions", "rewards", "terminals", "timeouts")}
    for key, column in columns.items():
        rows = len(column) if column.ndim else 0
        if rows != n:
            raise DatasetError(f"{path}: '{key}' has {rows} rows but 'observations' has {n}: all D4RL keys must "
                               "have one row per transition")
        if key != "actions" and column.size != n:
            raise DatasetError(f"{path}: '{key}' has shape {column.shape}: one value per row expected")
    return columns


def _read_d4rl(f: h5py.File, path: Path) -> TransitionDataset:
    """D4RL's own files (observations, actions, rewards, terminals, timeouts; no next_observations),
    as d4rl.qlearning_dataset reads them: s' = the next row's s, and a step that times out is dropped
    (its s' is the next episode's start), as is the file's last step. The step before a dropped one is
    kept as a timeout, so fdq still sees where each episode ends."""
    obs = np.asarray(f["observations"][()])
    n = len(obs)
    columns = _d4rl_columns(f, path, n)
    timeouts = columns["timeouts"].reshape(-1).astype(bool)
    terminals = columns["terminals"].reshape(-1).astype(bool)
    keep = ~timeouts
    keep[-1] = False
    index = np.flatnonzero(keep)
    ends = np.zeros(n, bool)
    ends[:-1] = ~keep[1:]  # the step before a dropped one ends its episode
    rewards = columns["rewards"].reshape(-1)
    if obs.ndim == 2:  # NaN named by the file's row: the derived rows are renumbered
        refuse_non_finite(path, {"observations": (obs, np.union1d(index, index + 1)),
                                 "actions": (columns["actions"], index), "rewards": (rewards, index)})
    attrs = decode_attrs(f.attrs, path)
    attrs.update(source=str(path), source_format="d4rl")
    try:
        return TransitionDataset(observations=obs[index], actions=columns["actions"][index], rewards=rewards[index],
                                 next_observations=obs[index + 1], terminals=terminals[index],
                                 timeouts=(ends & ~terminals)[index], attrs=attrs)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def read_robomimic(path: str | os.PathLike, obs_keys: Sequence[str] | None = None) -> TransitionDataset:
    """Read a robomimic file with a chosen list of low-dim observation keys."""
    with h5py.File(path, "r") as f:
        return _read_robomimic(f, Path(path), obs_keys)


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes (what `sha256sum` prints), streamed."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def dataset_content_sha256(path: str | os.PathLike) -> str:
    """One hash naming a dataset file's content, for a run's config: a file that carries fdq's
    `content_sha256` attribute (per-column hashes, verified on every read): the sha256 of that
    attribute's text as stored, so it stays what it is when only the compression changes; any other
    file (robomimic, older fdq files): the sha256 of its bytes (what `sha256sum` prints)."""
    with h5py.File(path, "r") as f:
        stored = f.attrs.get(HASH_ATTR)
    if stored is not None:
        text = stored.encode() if isinstance(stored, str) else bytes(stored)
        return hashlib.sha256(text).hexdigest()
    return file_sha256(path)


def json_safe(value: Any) -> bool:
    """Whether an attribute value survives JSON (the attrs a JSON-metadata format can carry)."""
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True
