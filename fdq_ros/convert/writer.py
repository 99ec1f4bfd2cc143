"""Write transitions to the fdq HDF5 dataset format incrementally, atomically.

Same layout as fdq_core's dataset files (D4RL keys + self-describing root attributes), but appended
in blocks so the converter never holds the whole dataset in memory. The file is written under a
temporary name next to the target and renamed only after `commit()`: a failed or interrupted
conversion never leaves a file that looks complete.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fdq_core.atomic import publish, temp_beside

FDQ_FORMAT_VERSION = 1
KEYS_FLOAT = ("observations", "actions", "rewards", "next_observations")
KEYS_BOOL = ("terminals", "timeouts")


class DatasetWriteError(Exception):
    """The dataset file could not be written."""


class StreamingDatasetWriter:
    """Append transitions in blocks; `commit(attrs)` finalises, `abort()` removes the temp file."""

    def __init__(self, path: str | Path, obs_dim: int, act_dim: int, block: int = 4096) -> None:
        self.path = Path(path)
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.block = block
        self.count = 0
        try:
            self.tmp_path = temp_beside(self.path, suffix=".partial")
        except OSError as err:
            raise DatasetWriteError(f"{self.path}: cannot create the output file ({err})") from None
        # No chunk cache: blocks are written whole, and HDF5's cache otherwise grows with the file
        # (measured: +25 MB RSS for 200k transitions; flat without it).
        self._file = h5py.File(self.tmp_path, "w", rdcc_nbytes=0)
        shapes = {
            "observations": (obs_dim,), "next_observations": (obs_dim,), "actions": (act_dim,),
            "rewards": (), "terminals": (), "timeouts": (), "episode_ids": (), "stamps_ns": (),
        }
        dtypes = {k: np.float32 for k in KEYS_FLOAT} | {k: np.bool_ for k in KEYS_BOOL}
        dtypes |= {"episode_ids": np.int64, "stamps_ns": np.int64}
        self._dsets = {
            key: self._file.create_dataset(
                key, shape=(0, *shape), maxshape=(None, *shape), dtype=dtypes[key],
                chunks=(block, *shape),
            )
            for key, shape in shapes.items()
        }
        self._queue: list[Any] = []

    def extend(self, transitions: list[Any]) -> None:
        """Queue transitions (objects with obs, action, reward, next_obs, terminal, timeout,
        episode, stamp); they are stacked into arrays one block at a time."""
        self._queue.extend(transitions)
        if len(self._queue) >= self.block:
            self.flush()

    @property
    def pending_total(self) -> int:
        """Transitions appended so far (written or still queued)."""
        return self.count + len(self._queue)

    def flush(self) -> None:
        queue = self._queue
        n = len(queue)
        if not n:
            return
        columns = {
            "observations": [t.obs for t in queue],
            "actions": [t.action for t in queue],
            "rewards": [t.reward for t in queue],
            "next_observations": [t.next_obs for t in queue],
            "terminals": [t.terminal for t in queue],
            "timeouts": [t.timeout for t in queue],
            "episode_ids": [t.episode for t in queue],
            "stamps_ns": [t.stamp for t in queue],
        }
        for key, values in columns.items():
            dset = self._dsets[key]
            dset.resize(self.count + n, axis=0)
            # float64 first: numpy's float64 path for nested Python floats is the fast one.
            array = np.asarray(values, dtype=np.float64 if dset.dtype == np.float32 else dset.dtype)
            dset[self.count :] = array.astype(dset.dtype, copy=False)
        self.count += n
        queue.clear()

    def commit(self, attrs: Mapping[str, Any]) -> Path:
        """Write the root attributes, close, and atomically rename onto the target path."""
        try:
            self.flush()
            for key, value in attrs.items():
                self._file.attrs[key] = _attr(value)
            self._file.attrs["fdq_format_version"] = FDQ_FORMAT_VERSION
            self._file.attrs["obs_dim"] = self.obs_dim
            self._file.attrs["act_dim"] = self.act_dim
            self._file.attrs["num_transitions"] = self.count
            self._file.close()
            publish(self.tmp_path, self.path)
        except (OSError, ValueError, TypeError) as err:
            self.abort()
            raise DatasetWriteError(f"{self.path}: writing failed ({err}); nothing was written") from None
        return self.path

    def abort(self) -> None:
        try:
            self._file.close()
        except Exception:  # noqa: BLE001 - closing a broken file is best effort
            pass
        self.tmp_path.unlink(missing_ok=True)


def _attr(value: Any) -> Any:
    """HDF5 attributes hold strings and numbers; lists and dicts go in as JSON."""
    if isinstance(value, (list, dict, tuple)):
        return json.dumps(value)
    return value
