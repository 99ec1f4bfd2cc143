"""Checkpoint files: written atomically with a content hash, read back only when intact.

Why a hash: torch's zip does not check its CRCs on load, so one flipped bit in a checkpoint resumed
silently, the losses went NaN and the exported policy, with a valid hash of its own, commanded NaN.
A checkpoint is now the torch-saved state serialised once more as bytes, beside their sha256:
`read_checkpoint` verifies the bytes before torch reads them (`weights_only=True` throughout: a
checkpoint is data, never code). Files written before the hash (a bare state dict, `format` 1)
still load, so an older run can resume; a file of this format without its hash is refused.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from fdq_core.atomic import atomic_path
from fdq_core.errors import FdqError

FORMAT = "fdq-checkpoint-2"  # the hashed envelope; the state inside keeps its own `format`


class CheckpointError(FdqError, RuntimeError):
    """A checkpoint that cannot be used: damaged, foreign, or from a run with other settings."""


def write_checkpoint(state: dict[str, Any], path: str | os.PathLike) -> Path:
    """Save `state` to `path` atomically inside the hashed envelope."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getvalue()
    envelope = {"format": FORMAT, "content_sha256": hashlib.sha256(payload).hexdigest(), "state": payload}
    buffer = io.BytesIO()
    torch.save(envelope, buffer)
    with atomic_path(path) as tmp:
        try:  # written by Python, so a full disk is an OSError naming the file, not torch's RuntimeError
            with open(tmp, "wb") as handle:
                handle.write(buffer.getbuffer())
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(path)) from None
    return Path(path)


_UNREADABLE = (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, zipfile.BadZipFile, KeyError,
               AttributeError, TypeError, IndexError, OverflowError, UnicodeDecodeError,
               OSError)  # a file cut short: torch's reader raises "[Errno 22] Invalid argument"


def read_checkpoint(path: str | os.PathLike, device: str = "cpu") -> dict[str, Any]:
    """The state dict of an intact checkpoint at `path`, tensors on `device`; CheckpointError naming
    the file for a missing, truncated, damaged or foreign one."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found: give a run directory's checkpoint.pt or "
                              "checkpoints/step_<N>.pt (kept with --keep-checkpoints)")
    foreign = (f"{path}: not a readable training checkpoint ({{}}): give a checkpoint written by fdq-train, "
               "the trainer node or a job's run, or delete it to start the run over")
    try:
        outer = torch.load(path, map_location=device, weights_only=True)
    except _UNREADABLE as exc:
        raise CheckpointError(foreign.format(_why(exc))) from None
    if not isinstance(outer, dict):
        raise CheckpointError(foreign.format(f"a {type(outer).__name__}, not a dict"))
    if outer.get("format") != FORMAT:
        return outer  # written before the envelope: the caller checks its state's format
    payload, expected = outer.get("state"), outer.get("content_sha256")
    if not isinstance(payload, bytes) or not isinstance(expected, str):
        raise CheckpointError(f"{path}: a {FORMAT} checkpoint without its state or content hash: it was altered or "
                              "damaged; delete it to start the run over, or restore a copy")
    if hashlib.sha256(payload).hexdigest() != expected:
        raise CheckpointError(f"{path} is damaged: its content hash differs from the one written with it "
                              f"({expected[:12]}...); delete it to start the run over, or restore a copy")
    try:
        state = torch.load(io.BytesIO(payload), map_location=device, weights_only=True)
    except _UNREADABLE as exc:
        raise CheckpointError(foreign.format(_why(exc))) from None
    if not isinstance(state, dict):
        raise CheckpointError(foreign.format(f"a {type(state).__name__}, not a dict"))
    return state


def _why(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0][:160]}" if lines else type(exc).__name__
