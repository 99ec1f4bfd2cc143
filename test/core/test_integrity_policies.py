"""Fault injection on policy files: a damaged, truncated or empty .pt2 is refused in one line that
names the file, wherever it is loaded; it is never served as a silently different policy."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from fdq_core.data.dataset import Normalizer
from fdq_core.errors import FdqError
from fdq_core.export import HASH_KEY, METADATA_FILE, PolicyFileError, export_policy, load_policy
from fdq_core.inference import LoadedPolicy

OBS_DIM, ACT_DIM = 6, 3
N_RANDOM, N_ZEROS, N_TRUNCATED = 16, 6, 14


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    actor = torch.nn.Sequential(torch.nn.Linear(OBS_DIM, 32), torch.nn.ReLU(), torch.nn.Linear(32, ACT_DIM),
                                torch.nn.Tanh())
    normalizer = Normalizer.fit(np.random.default_rng(0).normal(2.0, 3.0, size=(100, OBS_DIM)))
    path = tmp_path_factory.mktemp("clean") / "policy.pt2"
    return export_policy(actor, normalizer, path, {"act_dim": ACT_DIM, "feature_names": [f"x{i}" for i in range(OBS_DIM)]})


INPUTS = np.random.default_rng(1).normal(2.0, 6.0, size=(16, OBS_DIM)).astype(np.float32)


def outputs(path: Path) -> tuple[np.ndarray, dict]:
    """The exported module's actions on fixed inputs, as the policy node would compute them."""
    policy = LoadedPolicy(path, backend="module")
    return np.stack([policy(x) for x in INPUTS]), policy.metadata


def damaged_cases(data: bytes) -> list[tuple[str, bytes]]:
    """200 random bytes at seeded offsets, 200 zero bytes (the issue's "finite but different"
    case), truncations at seeded lengths and the ends, and an empty file."""
    rng = np.random.default_rng(17)
    cases = []
    for off in sorted(int(o) for o in rng.integers(0, len(data) - 200, N_RANDOM)):
        cases.append((f"random@{off}", data[:off] + rng.integers(0, 256, 200, dtype=np.uint8).tobytes() + data[off + 200:]))
    for off in np.linspace(0, len(data) - 200, N_ZEROS).astype(int):
        cases.append((f"zeros@{off}", data[:off] + bytes(200) + data[off + 200:]))
    lengths = {1, 100, len(data) // 2, len(data) - 22, len(data) - 1, *(int(n) for n in rng.integers(1, len(data), 9))}
    cases += [(f"truncated@{n}", data[:n]) for n in sorted(lengths)]
    cases.append(("empty", b""))
    return cases


def test_every_damaged_policy_is_refused_or_bit_identical(clean, tmp_path):
    ref, ref_meta = outputs(clean)
    cases = damaged_cases(clean.read_bytes())
    assert len(cases) >= N_RANDOM + N_ZEROS + 12
    outcome: dict[str, str] = {}
    for name, blob in cases:
        path = tmp_path / f"{name}.pt2"
        path.write_bytes(blob)
        try:
            got, meta = outputs(path)
        except PolicyFileError as exc:
            message = str(exc)
            assert "\n" not in message and str(path) in message, f"{name}: {message!r}"
            outcome[name] = "refused"
            continue
        # Served: only if the bytes hit something no reader uses (same outputs, same metadata).
        assert np.array_equal(got, ref) and meta == ref_meta, f"{name}: a damaged policy was served with other outputs"
        outcome[name] = "identical"
    assert all(outcome[n] == "refused" for n in outcome if n.startswith(("truncated", "empty"))), outcome
    # Random bytes inside a member always fail its CRC-32: most of the sweep must be refused.
    assert sum(v == "refused" for k, v in outcome.items() if k.startswith("random")) >= N_RANDOM - 2, outcome


def test_export_carries_a_content_hash_that_catches_a_rewritten_archive(clean, tmp_path):
    """The hash covers what the CRCs cannot: an archive rebuilt around changed weights (fresh CRCs)."""
    meta = load_policy(clean)[1]
    assert len(meta[HASH_KEY]) == 64
    tampered = tmp_path / "tampered.pt2"
    with zipfile.ZipFile(clean) as src, zipfile.ZipFile(tampered, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith("data/weights/weight_0"):
                data = bytes([data[0] ^ 1]) + data[1:]
            dst.writestr(info.filename, data)
    with zipfile.ZipFile(tampered) as z:
        assert z.testzip() is None  # every CRC is valid
    with pytest.raises(PolicyFileError, match=r"tampered\.pt2 is damaged: its content hash differs"):
        load_policy(tampered)


def _rewritten(clean: Path, out: Path, edit) -> Path:
    """`clean` rebuilt with its metadata changed by `edit(meta)`, every zip CRC valid again."""
    with zipfile.ZipFile(clean) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith(f"extra/{METADATA_FILE}"):
                meta = json.loads(data)
                edit(meta)
                data = json.dumps(meta).encode()
            dst.writestr(info.filename, data)
    return out


def test_the_metadata_is_inside_the_hash(clean, tmp_path):
    """What the node deploys by (the embedded spec, fingerprint, bounds) cannot be edited under valid CRCs."""
    edited = _rewritten(clean, tmp_path / "edited.pt2", lambda m: m.update(action_high=5.0))
    with pytest.raises(PolicyFileError, match=r"edited\.pt2 is damaged: its content hash differs"):
        load_policy(edited)


def test_a_policy_of_this_format_without_its_hash_is_refused(clean, tmp_path):
    """A renamed or deleted hash key is no way back to the rules of older files."""
    renamed = _rewritten(clean, tmp_path / "renamed.pt2", lambda m: m.update(content_sha257=m.pop(HASH_KEY)))
    with pytest.raises(PolicyFileError, match=r"renamed\.pt2 has no content_sha256, which its format fdq-policy-2 "
                       "requires: it was altered"):
        load_policy(renamed)


def test_a_policy_1_file_loads_with_its_members_hash_checked(clean, tmp_path):
    """fdq-policy-1 (before the metadata was hashed): its hash over the members alone still holds."""
    from fdq_core.export import _content_hash, _read_members

    members = _read_members(clean, "clean")
    old = _rewritten(clean, tmp_path / "old.pt2",
                     lambda m: m.update(format="fdq-policy-1", content_sha256=_content_hash(members, None)))
    assert np.array_equal(outputs(old)[0], outputs(clean)[0])
    weights = tmp_path / "old_weights.pt2"
    with zipfile.ZipFile(old) as src, zipfile.ZipFile(weights, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            data = src.read(info)
            dst.writestr(info.filename, bytes([data[0] ^ 1]) + data[1:] if info.filename.endswith("weight_0") else data)
    with pytest.raises(PolicyFileError, match="content hash differs"):
        load_policy(weights)


def test_a_policy_exported_before_the_hash_still_loads_with_its_crcs_checked(clean, tmp_path):
    module, meta = load_policy(clean)
    legacy = tmp_path / "legacy.pt2"
    program = torch.export.load(str(clean))
    old_meta = {**{k: v for k, v in meta.items() if k != HASH_KEY}, "format": "fdq-policy-1"}
    torch.export.save(program, str(legacy), extra_files={METADATA_FILE: json.dumps(old_meta)})
    got, got_meta = outputs(legacy)
    assert np.array_equal(got, outputs(clean)[0]) and HASH_KEY not in got_meta
    data = bytearray(legacy.read_bytes())
    data[400:600] = bytes(200)
    legacy.write_bytes(bytes(data))
    with pytest.raises(PolicyFileError, match="legacy.pt2 is damaged or truncated"):
        load_policy(legacy)


def test_policy_errors_are_fdq_errors():
    assert issubclass(PolicyFileError, FdqError)


def test_policy_node_and_evaluate_exit_2_in_one_line_on_a_truncated_policy(clean, tmp_path, capsys):
    from fdq_ros.nodes.runtime import child_env
    from fdq_ros.tools.evaluate import main as evaluate_main

    bad = tmp_path / "truncated.pt2"
    bad.write_bytes(clean.read_bytes()[:5000])
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "-p", f"policy:={bad}"],
                          env=child_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "damaged or truncated" in lines[0], proc.stderr

    out = tmp_path / "eval"
    assert evaluate_main(["--policy", str(bad), "--out", str(out), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "damaged or truncated" in err[0], err
    assert not out.exists()


def test_an_alias_bomb_in_a_policys_embedded_spec_is_refused_at_load(tmp_path):
    """A policy file carrying a 'billion laughs' task spec: before, the policy node was still loading after
    200 s at 4.5 GB. Now the spec is refused in one line before it expands, and the node exits 2."""
    import yaml

    from fdq_core.safe_yaml import YamlBudgetError
    from fdq_ros.nodes.runtime import child_env
    from fdq_ros.spec.contract import spec_from_metadata
    from fdq_ros.spec.task_spec import load_task_spec
    from helpers import yaml_bomb

    lift = load_task_spec("lift")
    torch.manual_seed(0)
    actor = torch.nn.Sequential(torch.nn.Linear(lift.obs_dim, 8), torch.nn.Tanh(), torch.nn.Linear(8, lift.act_dim))
    normalizer = Normalizer.identity(lift.obs_dim)
    spec_text = yaml.safe_dump(lift.raw, sort_keys=False) + yaml_bomb(9)  # 10^9 leaves
    path = export_policy(actor, normalizer, tmp_path / "bomb.pt2",
                         {"act_dim": lift.act_dim, "feature_names": lift.feature_names, "task_spec": spec_text})
    meta = load_policy(path)[1]
    with pytest.raises(YamlBudgetError, match="aliases expand to more than"):
        spec_from_metadata(meta, str(path))
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.nodes.policy", "--ros-args", "-p", f"policy:={path}"],
                          env=child_env(), capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "bomb.pt2" in lines[0] and "aliases expand" in lines[0], proc.stderr


def test_a_zip_bomb_posing_as_a_policy_is_refused_unread(tmp_path):
    """A .pt2 whose member deflates to 300 MB (from about 300 KB): refused from its declared sizes,
    before a byte of it is expanded."""
    bomb = tmp_path / "bomb.pt2"
    block = bytes(1 << 20)
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as archive, archive.open("bomb/data/0", "w") as member:
        for _ in range(300):
            member.write(block)
    assert bomb.stat().st_size < 2_000_000
    with pytest.raises(PolicyFileError, match=r"bomb\.pt2 would expand to 314,572,800 bytes.*zip bomb"):
        load_policy(bomb)
