"""The bf16 guard (fdq_core/precision.py): bf16 autocast is refused where the device would emulate
it (measured 8x slower than float32 on an AVX2-only CPU), allowed where it is native; the CPU at
hand does not decide these tests, its flags are set by each."""

from __future__ import annotations

import pytest
import torch

from fdq_core import precision
from fdq_core.cli import train_main
from fdq_core.data import write_hdf5
from fdq_core.training import TrainConfig, Trainer
from helpers import linear_system_dataset


def with_flags(monkeypatch, flags: set[str]) -> None:
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))


@pytest.mark.parametrize("flags,native", [({"avx2", "fma"}, False), ({"avx2", "avx512f", "avx512bw"}, False),
                                          ({"avx512f", "avx512_bf16"}, True), ({"avx2", "amx_bf16"}, True),
                                          ({"fp", "asimd", "bf16"}, True)])
def test_only_native_bf16_flags_allow_it(monkeypatch, flags, native):
    with_flags(monkeypatch, flags)
    reason = precision.bf16_refusal("cpu")
    assert (reason is None) == native
    if not native:
        assert "no native bfloat16" in reason and "8x slower" in reason


def test_a_trainer_refuses_emulated_bf16_and_builds_with_native(monkeypatch, tmp_path):
    dataset = linear_system_dataset(100)
    config = TrainConfig(total_steps=2, batch_size=16, progress=False,
                         algo_params={"hidden_sizes": [16, 16], "bf16": True})
    with_flags(monkeypatch, {"avx2"})
    with pytest.raises(precision.PrecisionError, match="bf16=true refused: .* Leave bf16 off here"):
        Trainer(config, dataset, tmp_path / "refused")
    assert not (tmp_path / "refused").exists()
    with_flags(monkeypatch, {"avx512_bf16"})
    trainer = Trainer(config, dataset, tmp_path / "native")
    assert trainer.algo.config.bf16 and trainer.run().finished
    # float32 is never refused, whatever the CPU
    with_flags(monkeypatch, {"avx2"})
    off = TrainConfig(total_steps=2, batch_size=16, progress=False, algo_params={"hidden_sizes": [16, 16]})
    Trainer(off, dataset, tmp_path / "float32")


def test_fdq_train_says_why_in_one_line_and_exits_2(monkeypatch, tmp_path, capsys):
    data = write_hdf5(tmp_path / "toy.hdf5", linear_system_dataset(100))
    with_flags(monkeypatch, {"avx2"})
    out = tmp_path / "run"
    assert train_main(["--dataset", str(data), "--out", str(out), "--steps", "2", "--batch-size", "16",
                       "--set", "bf16=true", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fdq-train: error: bf16=true refused:") and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_a_gpu_without_bf16_is_refused(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert "no native bfloat16" in precision.bf16_refusal("cuda")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert precision.bf16_refusal("cuda:0") is None
