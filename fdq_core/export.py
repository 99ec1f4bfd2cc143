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

ONNX (`export_policy` to a path ending in .onnx; `fdq-export --format onnx`): the same torch.export
program converted by torch's dynamo-based ONNX exporter (onnxscript), opset ONNX_OPSET, one input
`obs` (batch, obs_dim) and one output `action` (batch, act_dim), normalisation and clipping inside.
The metadata is the .pt2's (format `fdq-policy-onnx-1`), one metadata_props entry per top-level key,
its value as JSON, so any ONNX tool shows it. Integrity: the file is the model's bytes, then one more
metadata_props entry, `content_sha256` = sha256 of every byte before it (protobuf merges a repeated
field written twice, so ONNX readers see an ordinary model). The reader checks it on the raw bytes,
before any parser sees them, with no onnx package: a truncated, damaged or edited file is refused.
At export the .onnx is run by ONNX Runtime on probe states and must give the torch program's actions
to float32 rounding, or nothing is written. A graph that draws random numbers (BCQ with
policy_latents=fresh) is not exported: ONNX Runtime's generator is not torch's.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fdq_core.action_bounds import ActionBounds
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


class OnnxExportError(FdqError, ValueError):
    """A policy that cannot be written as an ONNX model that reproduces its .pt2: nothing written."""


ONNX_FORMAT = "fdq-policy-onnx-1"
ONNX_SUFFIX = ".onnx"
# Opset 18: what torch's exporter emits natively for these graphs, and what ONNX Runtime has run since
# 1.14 (robots' runtimes lag behind).
ONNX_OPSET = 18
ONNX_INPUT, ONNX_OUTPUT = "obs", "action"
# The last bytes of an fdq .onnx: ModelProto field 14 (metadata_props, length-delimited: tag 0x72), an
# 82-byte StringStringEntryProto {1: key "content_sha256" (14 bytes), 2: value (64 hex digits)}.
_ONNX_TRAILER_PREFIX = b"\x72\x52\x0a\x0e" + HASH_KEY.encode() + b"\x12\x40"
_ONNX_TRAILER_LEN = len(_ONNX_TRAILER_PREFIX) + 64
# "Float32 rounding" as LoadedPolicy's numpy check has it: |onnx - torch| <= atol + rtol * |torch|.
ONNX_RTOL = ONNX_ATOL = 1e-5
# A graph that picks its action by an argmax (BCQ: over the Q of its candidates) may pick another
# candidate where two Q values are within float32 rounding: up to this share of the probe states may
# differ there; an exporter bug shows on most of them.
ARGMAX_FLIP_SHARE = 1 / 8


def is_onnx_path(path: str | os.PathLike) -> bool:
    """Whether a policy path names an ONNX model (by its suffix, as export_policy writes it)."""
    return Path(path).suffix.lower() == ONNX_SUFFIX


class DeployablePolicy(nn.Module):
    """obs (B, obs_dim) -> clip(actor((obs - mean) / std), low, high); with `bounds` scaled (fdq_core.action_bounds),
    the actor's [-1, 1] mapped to each axis's [low, high] first."""

    mean: torch.Tensor  # buffers, registered in __init__
    std: torch.Tensor
    action_mid: torch.Tensor  # (scaled bounds only)
    action_half: torch.Tensor
    action_lo: torch.Tensor
    action_hi: torch.Tensor

    def __init__(self, actor: nn.Module, normalizer: Normalizer, low: float, high: float,
                 bounds: ActionBounds | None = None) -> None:
        super().__init__()
        self.actor = actor
        self.register_buffer("mean", torch.as_tensor(normalizer.mean))
        self.register_buffer("std", torch.as_tensor(normalizer.std))
        self.low, self.high = float(low), float(high)
        self.scaled = bounds is not None and bounds.scaled
        if bounds is not None and bounds.scaled:
            for name, value in (("action_mid", bounds.mid), ("action_half", bounds.half), ("action_lo", bounds.low),
                                ("action_hi", bounds.high)):
                self.register_buffer(name, torch.as_tensor(value, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        action = self.actor((obs - self.mean) / self.std)
        if self.scaled:  # (Min / Max, not Clip: ONNX's Clip takes one bound for every axis)
            return torch.minimum(torch.maximum(action * self.action_half + self.action_mid, self.action_lo),
                                 self.action_hi)
        return action.clamp(self.low, self.high)


def export_policy(
    actor: nn.Module,
    normalizer: Normalizer,
    path: str | os.PathLike,
    metadata: dict[str, Any],
    low: float = -1.0,
    high: float = 1.0,
    probe: np.ndarray | None = None,
    bounds: ActionBounds | None = None,
) -> Path:
    """Export to `path` atomically: a .pt2, or (a path ending in .onnx) an ONNX model of the same
    program (see the module docstring). `metadata` must be JSON-serialisable. The policy's commands
    on `probe` states (raw, (N, obs_dim); default: the normaliser's mean and +-2 std) must be finite,
    and so must its weights: NonFinitePolicyError otherwise, and nothing is written. `bounds` (a run's,
    fdq_core.action_bounds) stands for low / high: one number each, or scaled, per axis."""
    import copy

    path = Path(path)
    bound_meta: dict[str, Any] = {"action_low": low, "action_high": high}
    if bounds is not None:
        low, high = float(bounds.low.min()), float(bounds.high.max())
        bound_meta = bounds.metadata() if bounds.scaled else {"action_low": low, "action_high": high}
    module = DeployablePolicy(copy.deepcopy(actor).cpu().eval(), normalizer, low, high, bounds).eval()
    check_finite_policy(module, normalizer, probe)
    obs_dim = int(normalizer.mean.shape[0])
    example = (torch.zeros(2, obs_dim),)
    batch = torch.export.Dim("batch", min=1, max=65536)
    program = torch.export.export(module, example, dynamic_shapes=({0: batch},))
    meta = {**metadata, "obs_dim": obs_dim, **bound_meta, "format": POLICY_FORMAT}
    if is_onnx_path(path):
        states = onnx_check_states(normalizer, probe)
        return save_onnx_policy(program, path, {**meta, "format": ONNX_FORMAT}, states)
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
    if kind == "policy" and str(meta.get("format", "")).startswith("fdq-monitor"):  # the file beside policy.pt2
        raise PolicyFileError(f"policy file {path} is an fdq dynamics monitor (format {meta['format']!r}), not a "
                              "policy: serve the run's policy.pt2 (a monitor goes to the node's `monitor` parameter)")
    extra = {METADATA_FILE: ""}
    try:
        program = torch.export.load(str(path), extra_files=extra)
    except (RuntimeError, ValueError, KeyError, OSError) as exc:  # intact zip, but not a program torch reads
        raise PolicyFileError(f"{kind} file {path} passed its checksums but torch {torch.__version__} cannot load "
                              f"it ({_one_line(exc)}): export it again with this version") from exc
    return program.module(), meta


# --- ONNX -----------------------------------------------------------------------------------------


def onnx_check_states(normalizer: Normalizer, probe: np.ndarray | None = None, n: int = 64,
                      max_probe: int = 256) -> np.ndarray:
    """Raw states the export checks ONNX Runtime against the torch program on: the first `max_probe`
    of `probe` (if any), the normaliser's mean and +-2 std, `n` seeded draws of mean + std * N(0, 1),
    and +-10 std (clipped commands) (float32, (N, obs_dim))."""
    mean, std = np.asarray(normalizer.mean, np.float32), np.asarray(normalizer.std, np.float32)
    draws = mean + std * np.random.default_rng(0).standard_normal((n, mean.shape[0]), dtype=np.float32)
    parts = [] if probe is None else [np.asarray(probe, np.float32).reshape(-1, mean.shape[0])[:max_probe]]
    parts += [np.stack([mean - 2 * std, mean, mean + 2 * std, mean - 10 * std, mean + 10 * std]), draws]
    return np.concatenate(parts).astype(np.float32)


def save_onnx_policy(program: torch.export.ExportedProgram, path: str | os.PathLike, meta: dict[str, Any],
                     states: np.ndarray) -> Path:
    """Write `program` as an ONNX model with `meta` (plus its content hash) to `path` atomically, after
    checking that ONNX Runtime runs it to the program's actions on `states` (float32 rounding)."""
    path = Path(path)
    meta = {k: v for k, v in meta.items() if k != HASH_KEY}
    if meta.get("format") != ONNX_FORMAT:
        raise ValueError(f"save_onnx_policy writes the format {ONNX_FORMAT}, got {meta.get('format')!r}")
    random_ops = sorted({str(node.target) for node in program.graph.nodes if node.op == "call_function"
                         and torch.Tag.nondeterministic_seeded in getattr(node.target, "tags", ())})
    if random_ops:
        raise OnnxExportError(f"the policy draws random numbers in its graph ({', '.join(random_ops)}; e.g. BCQ "
                              "with policy_latents=fresh): ONNX Runtime's generator is not torch's, so an .onnx would "
                              "command other actions than the .pt2: serve the .pt2, or train with "
                              "policy_latents=fixed (the default)")
    try:
        import onnx
        import onnxscript  # noqa: F401 - torch's dynamo exporter needs it
    except ImportError as exc:
        raise OnnxExportError(f"ONNX export needs the onnx and onnxscript packages ({_one_line(exc)}): "
                              "pip install -r requirements.txt") from exc
    model = _onnx_model(program)
    model.metadata_props.clear()
    for key in sorted(meta):
        model.metadata_props.add(key=key, value=json.dumps(meta[key], sort_keys=True))
    body = model.SerializeToString()
    trailer = onnx.ModelProto(metadata_props=[onnx.StringStringEntryProto(
        key=HASH_KEY, value=hashlib.sha256(body).hexdigest())]).SerializeToString()
    if len(trailer) != _ONNX_TRAILER_LEN or not trailer.startswith(_ONNX_TRAILER_PREFIX):
        raise OnnxExportError(f"protobuf {getattr(onnx, '__version__', '?')} wrote the content hash entry as "
                              f"{trailer[:8]!r}...: not the layout fdq reads; nothing written")
    with atomic_path(path, suffix=".tmp.onnx") as tmp:
        tmp.write_bytes(body + trailer)
        session, written = load_onnx_policy(tmp)
        if {k: v for k, v in written.items() if k != HASH_KEY} != json.loads(json.dumps(meta)):
            raise OnnxExportError(f"{path}: the metadata read back differs from the metadata written; nothing written")
        _check_onnx_agrees(session, program, states, path)
    return path


@contextlib.contextmanager
def _quiet_exporter() -> Any:
    """torch's ONNX exporter logs a warning per missing optional package (torchvision) and warns about
    its own deprecations: none of it is the user's to act on."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _onnx_model(program: torch.export.ExportedProgram) -> Any:
    """The ONNX ModelProto of `program` (torch's dynamo exporter; the batch dimension named `batch`)."""
    try:
        with _quiet_exporter():
            exported = torch.onnx.export(program, dynamo=True, input_names=[ONNX_INPUT], output_names=[ONNX_OUTPUT],
                                         opset_version=ONNX_OPSET, optimize=True, verbose=False)
    except Exception as exc:  # noqa: BLE001 - the exporter raises many kinds; all mean "not exportable"
        raise OnnxExportError(f"torch {torch.__version__}'s ONNX exporter cannot convert the policy "
                              f"({_one_line(exc)}); nothing written") from exc
    if exported is None:
        raise OnnxExportError("torch's ONNX exporter returned no model; nothing written")
    model = exported.model_proto
    graph = model.graph
    if [i.name for i in graph.input] != [ONNX_INPUT] or [o.name for o in graph.output] != [ONNX_OUTPUT]:
        raise OnnxExportError(f"torch's ONNX exporter named the inputs {[i.name for i in graph.input]} and the "
                              f"outputs {[o.name for o in graph.output]}, not [{ONNX_INPUT!r}] and [{ONNX_OUTPUT!r}]")
    batch = graph.input[0].type.tensor_type.shape.dim[0].dim_param
    if batch:  # the exporter's symbol (s0, s79, ...): one name a user can read
        for value in (*graph.input, *graph.output, *graph.value_info):
            for dim in value.type.tensor_type.shape.dim:
                if dim.dim_param == batch:
                    dim.dim_param = "batch"
    return model


def _check_onnx_agrees(session: Any, program: torch.export.ExportedProgram, states: np.ndarray,
                       path: Path) -> None:
    """OnnxExportError unless ONNX Runtime's actions on `states` (one at a time, as the node runs
    them) equal the torch program's to float32 rounding (ARGMAX_FLIP_SHARE aside for an argmax)."""
    module = program.module()
    with torch.inference_mode():
        ref = np.concatenate([module(torch.from_numpy(row[None].copy())).numpy() for row in states])
    got = np.concatenate([session.run(None, {ONNX_INPUT: row[None]})[0] for row in states])
    if got.shape != ref.shape:
        raise OnnxExportError(f"{path}: ONNX Runtime's actions have shape {got.shape[1:]}, the program's "
                              f"{ref.shape[1:]}; nothing written")
    close = np.isclose(got, ref, rtol=ONNX_RTOL, atol=ONNX_ATOL).all(axis=1)
    argmax = any(node.op == "call_function" and str(node.target).startswith(("aten.argmax", "aten.argmin"))
                 for node in program.graph.nodes)
    allowed = int(ARGMAX_FLIP_SHARE * len(states)) if argmax else 0
    if int((~close).sum()) > allowed:
        worst = float(np.nanmax(np.abs(got - ref)))
        raise OnnxExportError(f"{path}: ONNX Runtime's actions differ from the torch program's on "
                              f"{int((~close).sum())} of {len(states)} checked states (by up to {worst:.3g}): "
                              "the exporter mistranslated the graph; nothing written, serve the .pt2")


def verify_onnx_policy_file(path: str | os.PathLike) -> bytes:
    """The bytes of an intact fdq ONNX policy, checked against the content hash at their end before
    any parser reads them; PolicyFileError (naming the file) for an empty, truncated, damaged or
    edited file, or one not exported by fdq. Needs no onnx package."""
    where = f"policy file {path}"
    size = os.path.getsize(path)
    if size == 0:
        raise PolicyFileError(f"{where} is empty (0 bytes): export it again (fdq-export RUN --format onnx)")
    if size > MAX_UNPACKED_BYTES:
        raise PolicyFileError(f"{where} is {size:,} bytes, more than the {MAX_UNPACKED_BYTES:,} a policy may have: "
                              "refused unread; export it again")
    with open(path, "rb") as f:
        data = f.read()
    tail = data[-_ONNX_TRAILER_LEN:]
    if len(data) < _ONNX_TRAILER_LEN or not tail.startswith(_ONNX_TRAILER_PREFIX):
        raise PolicyFileError(f"{where} does not end in fdq's {HASH_KEY} entry ({size} bytes): it is truncated, "
                              "was edited by another tool, or is not an ONNX policy exported by fdq; do not serve "
                              "it; export it again (fdq-export RUN --format onnx) or restore a copy")
    expected = tail[len(_ONNX_TRAILER_PREFIX):].decode("ascii", "replace")
    if hashlib.sha256(data[:-_ONNX_TRAILER_LEN]).hexdigest() != expected:
        raise PolicyFileError(f"{where} is damaged: its content hash differs from the one written at export "
                              f"({expected[:12]}...): do not serve it; export it again or restore a copy")
    return data


def load_onnx_policy(path: str | os.PathLike, num_threads: int = 1) -> tuple[Any, dict[str, Any]]:
    """(onnxruntime.InferenceSession, metadata) of a verified fdq ONNX policy (see the module
    docstring). The session runs on the CPU with `num_threads` intra-op threads (0: onnxruntime's
    default), sequentially, its threads not spinning between calls (cores shared with the executor)."""
    data = verify_onnx_policy_file(path)
    try:
        import onnxruntime as ort  # type: ignore[import-untyped]  # no type information
    except ImportError as exc:
        raise PolicyFileError(f"policy file {path} is an ONNX model: serving it needs onnxruntime "
                              f"({_one_line(exc)}): pip install -r requirements.txt") from exc
    options = ort.SessionOptions()
    options.intra_op_num_threads = max(0, int(num_threads))
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3  # errors only: its warnings are about graph rewrites
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
        props = session.get_modelmeta().custom_metadata_map
    except Exception as exc:  # noqa: BLE001 - onnxruntime's own exception types (InvalidGraph, Fail, ...)
        raise PolicyFileError(f"policy file {path} passed its checksum but onnxruntime {ort.__version__} cannot "
                              f"load it ({_one_line(exc)}): export it again with this version") from exc
    try:
        meta = {k: v if k == HASH_KEY else json.loads(v) for k, v in props.items()}
    except ValueError as exc:
        raise PolicyFileError(f"policy file {path}: a metadata entry is not JSON ({_one_line(exc)}): it was not "
                              "exported by fdq; export it again") from exc
    if meta.get("format") != ONNX_FORMAT:
        raise PolicyFileError(f"policy file {path} has the format {meta.get('format')!r}, not {ONNX_FORMAT}: "
                              "export it again with this version (fdq-export RUN --format onnx)")
    return session, meta
