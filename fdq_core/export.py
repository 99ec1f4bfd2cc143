"""The deployable policy: one `torch.export` program (.pt2) that takes raw observations and returns
clipped actions, with normalisation baked in. It loads with plain torch (`torch.export.load`), no
fdq import, and carries its metadata (feature names, dims, bounds, task spec) inside the file.

Integrity: a damaged policy must never be served (a few flipped bytes in the weights give finite
but different commands). The file is a zip; `load_policy` reads every member through its CRC-32
and checks `content_sha256` in the metadata: sha256 over every member but the metadata itself and
torch's archive id (relative name, size and bytes, sorted by name), then over the metadata's own
content without the hash (canonical JSON), written at export. The metadata is covered because it is
what the node deploys by (the embedded task spec, its fingerprint, the bounds).

Formats: files of the formats written now (`fdq-policy-2`, the monitor's `fdq-monitor-2`) must carry
the hash: one without it was altered and is refused. `fdq-policy-1` files (exported before the
metadata was hashed) still load with their members' hash checked, and files from before any hash
with their zip CRCs checked: the CRCs catch accidental damage just as well, and refusing them would
strand every existing run's policy.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fdq_core.atomic import atomic_path
from fdq_core.data.dataset import Normalizer
from fdq_core.errors import FdqError

METADATA_FILE = "fdq_policy.json"
HASH_KEY = "content_sha256"
# Members the content hash leaves out: the metadata that holds it, and torch's id of the archive,
# which torch derives from every record, the metadata included (both still CRC-checked).
UNHASHED = (f"extra/{METADATA_FILE}", ".data/serialization_id")
# What a policy or monitor file may expand to (their members are stored uncompressed by torch, a few
# MB at most; BCQ's is the largest): a zip bomb's declared sizes are refused before anything is read.
MAX_UNPACKED_BYTES = 256 << 20
POLICY_FORMAT = "fdq-policy-2"
# Formats whose content hash is required and covers the metadata too (the files this version writes).
HASH_REQUIRED = (POLICY_FORMAT, "fdq-monitor-2")


class PolicyFileError(FdqError, ValueError):
    """A policy file that is empty, truncated, damaged or not an fdq export: never served."""


class NonFinitePolicyError(FdqError, ValueError):
    """A policy whose weights or commands are NaN or infinite: never written (a diverged run)."""


class DeployablePolicy(nn.Module):
    """obs (B, obs_dim) -> clip(actor((obs - mean) / std), low, high)."""

    mean: torch.Tensor  # buffers, registered in __init__
    std: torch.Tensor

    def __init__(self, actor: nn.Module, normalizer: Normalizer, low: float, high: float) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("mean", torch.as_tensor(normalizer.mean))
        self.register_buffer("std", torch.as_tensor(normalizer.std))
        self.low, self.high = float(low), float(high)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor((obs - self.mean) / self.std).clamp(self.low, self.high)


def export_policy(
    actor: nn.Module,
    normalizer: Normalizer,
    path: str | os.PathLike,
    metadata: dict[str, Any],
    low: float = -1.0,
    high: float = 1.0,
    probe: np.ndarray | None = None,
) -> Path:
    """Export to `path` (.pt2) atomically. `metadata` must be JSON-serialisable. The policy's commands
    on `probe` states (raw, (N, obs_dim); default: the normaliser's mean and +-2 std) must be finite,
    and so must its weights: NonFinitePolicyError otherwise, and nothing is written."""
    import copy

    path = Path(path)
    module = DeployablePolicy(copy.deepcopy(actor).cpu().eval(), normalizer, low, high).eval()
    check_finite_policy(module, normalizer, probe)
    obs_dim = int(normalizer.mean.shape[0])
    example = (torch.zeros(2, obs_dim),)
    batch = torch.export.Dim("batch", min=1, max=65536)
    program = torch.export.export(module, example, dynamic_shapes=({0: batch},))
    meta = {**metadata, "obs_dim": obs_dim, "action_low": low, "action_high": high, "format": POLICY_FORMAT}
    return save_program(program, path, meta)


def check_finite_policy(module: DeployablePolicy, normalizer: Normalizer, probe: np.ndarray | None) -> None:
    """NonFinitePolicyError unless every weight, and every command on `probe`, is finite."""
    if not all(bool(torch.isfinite(p).all()) for p in module.parameters()):
        raise NonFinitePolicyError("the policy to export holds NaN or infinite weights (a diverged run?): not exported")
    if probe is None:
        mean, std = np.asarray(normalizer.mean, np.float32), np.asarray(normalizer.std, np.float32)
        probe = np.stack([mean - 2 * std, mean, mean + 2 * std])
    with torch.no_grad():
        commands = module(torch.as_tensor(np.asarray(probe, np.float32)))
    bad = int((~torch.isfinite(commands)).any(dim=-1).sum())
    if bad:
        raise NonFinitePolicyError(f"the policy to export commands NaN or infinite values for {bad} of {len(commands)} "
                                   "checked states (a diverged run?): not exported")


def save_program(program: torch.export.ExportedProgram, path: str | os.PathLike, meta: dict[str, Any],
                 kind: str = "policy") -> Path:
    """Write `program` with `meta` (plus its content hash) to `path` atomically, verified. Shared by
    the policy and the deployment monitor, so both files carry the same integrity checks."""
    path = Path(path)
    meta = dict(meta)
    meta.pop(HASH_KEY, None)
    with atomic_path(path, suffix=".tmp.pt2") as tmp:
        # Twice: the hash covers the members the first save wrote (serialisation is deterministic;
        # the check below refuses to publish a file whose second save differs).
        if meta.get("format") not in HASH_REQUIRED:
            raise ValueError(f"save_program writes the formats {HASH_REQUIRED}, got {meta.get('format')!r}")
        torch.export.save(program, str(tmp), extra_files={METADATA_FILE: json.dumps(meta)})
        meta[HASH_KEY] = _content_hash(_read_members(tmp, str(path), kind), meta)
        torch.export.save(program, str(tmp), extra_files={METADATA_FILE: json.dumps(meta)})
        verify_policy_file(tmp, kind)
    return path


def _read_members(path: str | os.PathLike, name: str, kind: str = "policy") -> dict[str, bytes]:
    """Every member of the archive by its name below the archive's top folder, each read through
    its CRC-32; PolicyFileError naming `name` (and the member) if any of it is unreadable."""
    where = f"{kind} file {name}"
    size = os.path.getsize(path)
    if size == 0:
        raise PolicyFileError(f"{where} is empty (0 bytes): export it again ({kind}.pt2 of a training run)")
    members: dict[str, bytes] = {}
    rel = ""
    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
            unpacked = sum(info.file_size for info in infos)
            if unpacked > MAX_UNPACKED_BYTES:
                raise PolicyFileError(f"{where} would expand to {unpacked:,} bytes, more than the {MAX_UNPACKED_BYTES:,} "
                                      "a policy may have (a zip bomb?): refused unread; export it again")
            for info in infos:
                rel = info.filename.split("/", 1)[-1]
                if rel in members:
                    raise zipfile.BadZipFile("a member appears twice")
                members[rel] = archive.read(info)  # raises on a CRC-32 mismatch
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError) as exc:
        member = f"member {rel}: " if rel else ""
        why = "Bad CRC-32" if "CRC" in str(exc) else _one_line(exc)
        raise PolicyFileError(f"{where} is damaged or truncated ({size} bytes; {member}{why}): do not serve it; "
                              "export it again or restore a copy") from exc
    return members


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _content_hash(members: dict[str, bytes], meta: dict[str, Any] | None) -> str:
    """sha256 over (name, size, bytes) of every member but UNHASHED, in name order, then over `meta`
    without its hash as canonical JSON (None: the members only, the rule of `fdq-policy-1`)."""
    digest = hashlib.sha256()
    for rel in sorted(members):
        if rel in UNHASHED:
            continue
        data = members[rel]
        digest.update(rel.encode() + b"\0" + len(data).to_bytes(8, "little"))
        digest.update(data)
    if meta is not None:
        covered = {k: v for k, v in meta.items() if k != HASH_KEY}
        digest.update(b"metadata\0" + json.dumps(covered, sort_keys=True, separators=(",", ":")).encode())
    return digest.hexdigest()


def verify_policy_file(path: str | os.PathLike, kind: str = "policy") -> dict[str, Any]:
    """The metadata of an intact fdq policy (or monitor: `kind`) file; PolicyFileError (naming the
    file) for an empty, truncated or damaged one, or a file that is not an fdq export."""
    where = f"{kind} file {path}"
    members = _read_members(path, str(path), kind)
    raw = members.get(f"extra/{METADATA_FILE}")
    if raw is None:
        raise PolicyFileError(f"{where} has no readable extra/{METADATA_FILE}: it is damaged, or not a {kind} "
                              "exported by fdq: export it again (fdq-train or the trainer node)")
    try:
        meta = json.loads(raw)
    except (UnicodeDecodeError, ValueError) as exc:
        raise PolicyFileError(f"{where}: its {METADATA_FILE} is not JSON ({_one_line(exc)}): export it again") from exc
    if not isinstance(meta, dict):
        raise PolicyFileError(f"{where}: its {METADATA_FILE} is not a JSON object: export it again")
    expected = meta.get(HASH_KEY)
    hashed_format = meta.get("format") in HASH_REQUIRED
    if expected is None and hashed_format:
        raise PolicyFileError(f"{where} has no {HASH_KEY}, which its format {meta.get('format')} requires: it was "
                              "altered or damaged after export; do not serve it; export it again or restore a copy")
    if expected is not None and _content_hash(members, meta if hashed_format else None) != expected:
        raise PolicyFileError(f"{where} is damaged: its content hash differs from the one written at export "
                              f"({str(expected)[:12]}...): do not serve it; export it again or restore a copy")
    return meta


def load_policy(path: str | os.PathLike) -> tuple[nn.Module, dict[str, Any]]:
    """(callable module, metadata) of a verified policy file (see the module docstring); the load
    itself is exactly what a deployment without fdq would do."""
    return load_program(path)


def load_program(path: str | os.PathLike, kind: str = "policy") -> tuple[nn.Module, dict[str, Any]]:
    """(callable module, metadata) of a verified fdq .pt2 file (a policy, or a monitor: `kind`)."""
    meta = verify_policy_file(path, kind)
    extra = {METADATA_FILE: ""}
    try:
        program = torch.export.load(str(path), extra_files=extra)
    except (RuntimeError, ValueError, KeyError, OSError) as exc:  # intact zip, but not a program torch reads
        raise PolicyFileError(f"{kind} file {path} passed its checksums but torch {torch.__version__} cannot load "
                              f"it ({_one_line(exc)}): export it again with this version") from exc
    return program.module(), meta
