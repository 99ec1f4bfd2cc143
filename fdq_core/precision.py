"""What the training device can do: whether it exists here at all (`check_device`), and whether
bfloat16 autocast (AlgoConfig.bf16) pays on it, with the refusal where it does not (`check_bf16`).

On a CPU without native bf16 instructions, autocast still runs but emulates every bf16 matmul:
measured on an AVX2-only AMD EPYC, TD3+BC did 5.4 updates/s with bf16 against 41 in float32, 8x
slower. An opt-in that makes training slower is a trap, so it is refused there with the reason.
Native: the x86 flags avx512_bf16 or amx_bf16, or aarch64's bf16 feature, in /proc/cpuinfo; a GPU
that torch says supports bf16. Elsewhere (no /proc/cpuinfo) torch's oneDNN check decides.
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch

from fdq_core.errors import FdqError

NATIVE_CPU_FLAGS = frozenset({"avx512_bf16", "amx_bf16", "bf16"})  # x86 flags / aarch64 Features


class PrecisionError(FdqError, ValueError):
    """bf16 asked for on a device without native bf16."""


class DeviceError(FdqError, ValueError):
    """A torch device that is not one, or that this machine does not have."""


def check_device(device: str | torch.device) -> torch.device:
    """The device, or DeviceError saying why this machine cannot train on it (before anything is built,
    so a run refused here writes nothing)."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise DeviceError(f"device {device!r} is not a torch device ({e}): use cpu, cuda or cuda:N") from None
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            why = "this torch is built without CUDA" if torch.version.cuda is None else "no GPU is visible"
            raise DeviceError(f"device {str(device)!r}: {why} (torch {torch.__version__}); use --device cpu, "
                              "or a torch with CUDA on a machine with a GPU")
        if dev.index is not None and dev.index >= count:
            raise DeviceError(f"device {str(device)!r}: this machine has {count} GPU(s) (cuda:0..cuda:{count - 1})")
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise DeviceError(f"device {str(device)!r}: no Apple GPU (MPS) here; use --device cpu")
    elif dev.type not in ("cpu", "cuda", "mps"):
        raise DeviceError(f"device {str(device)!r}: fdq trains on cpu, cuda or mps")
    return dev


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The first CPU's flags (x86) or features (aarch64) from /proc/cpuinfo; empty where unreadable."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


def cpu_name() -> str:
    """The CPU model as /proc/cpuinfo names it (for messages and benchmark records)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model", "Hardware"):
                return value.strip()
    except OSError:
        pass
    return "this CPU"


def bf16_refusal(device: str | torch.device) -> str | None:
    """Why bf16 must not be used on `device`, or None when it runs natively there."""
    dev = torch.device(device)
    if dev.type == "cuda":
        if torch.cuda.is_available() and torch.cuda.is_bf16_supported():
            return None
        return f"{dev}: this GPU has no native bfloat16 (torch.cuda.is_bf16_supported() is False)"
    if dev.type != "cpu":
        return None  # other backends: torch's autocast decides
    flags = cpu_flags()
    if flags:
        if flags & NATIVE_CPU_FLAGS:
            return None
    elif torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return None
    return (f"{cpu_name()} has no native bfloat16 (no avx512_bf16 / amx_bf16 flag): autocast would emulate it, "
            "about 8x slower than float32 on such a CPU")


def check_bf16(device: str | torch.device) -> None:
    """Raise PrecisionError naming the device and what to do when bf16 would be emulated there."""
    reason = bf16_refusal(device)
    if reason is not None:
        raise PrecisionError(f"bf16=true refused: {reason}. Leave bf16 off here (float32 is faster), or "
                             "train on a CPU with AVX512-BF16/AMX or a GPU with bf16")
