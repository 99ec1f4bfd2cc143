"""ONNX policies: `fdq-export --format onnx` of every algorithm's tiny run gives the .pt2's commands
to float32 rounding, normalisation and clipping inside; the metadata round-trips; a damaged, edited
or foreign .onnx is refused in one line naming the file; a policy that draws random numbers is not
exported."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fdq_core.algos import ALGORITHMS, algorithm_class, make_algo_config
from fdq_core.cli import export_main
from fdq_core.data import Normalizer, TransitionDataset
from fdq_core.export import HASH_KEY, ONNX_FORMAT, OnnxExportError, PolicyFileError, export_policy
from fdq_core.inference import LoadedPolicy
from fdq_core.training import TrainConfig, Trainer, load_run

OBS_DIM, ACT_DIM = 6, 3
LOW, HIGH = -0.5, 0.5  # not [-1, 1]: the actors' [-1, 1] is mapped onto them (fdq_core.action_bounds)
# Float32 rounding, as LoadedPolicy's numpy check and the export's own check have it.
RTOL = ATOL = 1e-5
ALGOS = sorted(ALGORITHMS)


def tiny_dataset(seed: int = 0) -> TransitionDataset:
    rng = np.random.default_rng(seed)
    n = 200
    return TransitionDataset(rng.normal(2.0, 3.0, (n, OBS_DIM)), rng.uniform(-1, 1, (n, ACT_DIM)), rng.normal(size=n),
                             rng.normal(2.0, 3.0, (n, OBS_DIM)), np.arange(n) % 20 == 19, np.zeros(n, bool),
                             feature_names=[f"x{i}" for i in range(OBS_DIM)])


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A tiny trained run (8 steps, 32x32 networks, bounds +-0.5) of every registered algorithm."""
    out = {}
    for name in ALGOS:
        pretrain = 0.25 if algorithm_class(name).uses_q_network else 0.0
        cfg = TrainConfig(algo=name, total_steps=8, batch_size=16, pretrain_rate=pretrain, log_interval=8,
                          checkpoint_interval=8, progress=False, monitor=False, algo_params={"hidden_sizes": [32, 32]})
        run = tmp_path_factory.mktemp(name)
        meta = {"task_spec_fingerprint": f"fingerprint-{name}"}
        Trainer(cfg, tiny_dataset(), run, metadata=meta, action_bounds=(LOW, HIGH)).run()
        out[name] = run
    return out


@pytest.fixture(scope="module")
def onnx_files(runs, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("onnx")
    out = {}
    for name, run in runs.items():
        path = folder / f"{name}.onnx"
        assert export_main([str(run), "--format", "onnx", "--out", str(path)]) == 0
        out[name] = path
    return out


def observations(seed: int = 1) -> np.ndarray:
    """In-distribution states, states 30x out of range (commands clipped) and zeros, float32."""
    rng = np.random.default_rng(seed)
    inside = rng.normal(2.0, 3.0, (48, OBS_DIM))
    outside = rng.normal(2.0, 3.0, (16, OBS_DIM)) * 30
    return np.concatenate([inside, outside, np.zeros((1, OBS_DIM))]).astype(np.float32)


def bcq_ties(run: Path, obs: np.ndarray, got: np.ndarray) -> np.ndarray:
    """Per row: whether `got` is the clipped action of one of BCQ's candidates whose Q is within float32
    rounding of the best (where two candidates' Q are that close, rounding picks either)."""
    algo, normalizer, _ = load_run(run)
    policy = algo.actor.eval()
    with torch.no_grad():
        x = torch.as_tensor(normalizer(obs), dtype=torch.float32)
        k, (b, d) = policy.latents.shape[0], x.shape
        rep = x.unsqueeze(0).expand(k, b, d).reshape(k * b, d)
        z = policy.latents.unsqueeze(1).expand(k, b, policy.latents.shape[1]).reshape(k * b, -1)
        actions = policy.perturbation(rep, policy.vae.decode(rep, z))
        q = policy.critic(rep, actions)[0].reshape(k, b).numpy()
        candidates = (actions.reshape(k, b, -1) * (HIGH - LOW) / 2 + (HIGH + LOW) / 2).clamp(LOW, HIGH).numpy()
    near_best = q >= q.max(axis=0) - 1e-4 * np.maximum(1.0, np.abs(q).max(axis=0))
    is_candidate = np.isclose(candidates, got[None], rtol=RTOL, atol=ATOL).all(axis=-1)
    return (near_best & is_candidate).any(axis=0)


@pytest.mark.parametrize("name", ALGOS)
def test_onnx_export_gives_the_pt2_commands_to_float32_rounding(runs, onnx_files, name):
    pt2 = LoadedPolicy(runs[name] / "policy.pt2", backend="module")  # the exported program as torch loads it
    onnx = LoadedPolicy(onnx_files[name])
    assert onnx.backend == "onnxruntime" and onnx.module is None
    obs = observations()
    ref = np.stack([pt2(o) for o in obs])  # one at a time, as the node calls it
    got = np.stack([onnx(o) for o in obs])
    assert got.shape == ref.shape == (len(obs), ACT_DIM)
    assert got.min() >= LOW and got.max() <= HIGH
    assert (np.abs(ref[48:]) > 0.9 * HIGH).mean() > 0.3, "the out-of-range states should reach the bounds"
    with torch.inference_mode():  # batched too: the batch dimension is dynamic in both
        ref_batch = pt2.module(torch.from_numpy(obs)).numpy()
    got_batch = onnx.session.run(None, {"obs": obs})[0]
    if name == "bcq":  # argmax over the candidates' Q: a near-tie may pick the other, equally good one
        assert bcq_ties(runs[name], obs, ref.astype(np.float32)).all()  # the check rebuilds the .pt2's choice
        assert not bcq_ties(runs[name], obs, np.full_like(ref, 0.123, dtype=np.float32)).any()  # and no other
        for g, r in ((got, ref), (got_batch, ref_batch)):
            differs = ~np.isclose(g, r, rtol=RTOL, atol=ATOL).all(axis=1)
            assert differs.mean() <= 1 / 8, f"{differs.sum()} of {len(obs)} BCQ commands differ"
            assert bcq_ties(runs[name], obs, g.astype(np.float32))[differs].all(), "a differing BCQ command is no tie"
        return
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(got_batch, ref_batch, rtol=RTOL, atol=ATOL)


def test_the_metadata_round_trips_and_any_onnx_tool_reads_it(runs, onnx_files):
    import onnx

    pt2 = LoadedPolicy(runs["td3_bc"] / "policy.pt2")
    policy = LoadedPolicy(onnx_files["td3_bc"])
    meta = policy.metadata
    assert meta["format"] == ONNX_FORMAT and len(meta[HASH_KEY]) == 64
    same = {k for k in pt2.metadata if k not in ("format", HASH_KEY)}
    assert {k: meta[k] for k in same} == {k: pt2.metadata[k] for k in same}
    assert set(meta) == set(pt2.metadata)
    assert meta["task_spec_fingerprint"] == "fingerprint-td3_bc" and meta["algo"] == "td3_bc"
    assert (meta["obs_dim"], meta["act_dim"], meta["action_low"], meta["action_high"]) == (OBS_DIM, ACT_DIM, LOW, HIGH)
    model = onnx.load(str(onnx_files["td3_bc"]))  # plain onnx: a valid model, one entry per key
    onnx.checker.check_model(model)
    props = {p.key: p.value for p in model.metadata_props}
    assert props[HASH_KEY] == meta[HASH_KEY]
    assert {k: json.loads(v) for k, v in props.items() if k != HASH_KEY} == {k: v for k, v in meta.items() if k != HASH_KEY}
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["action"]
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"


def damaged(data: bytes) -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(5)
    cases = [(f"random@{o}", data[:o] + rng.integers(0, 256, 64, dtype=np.uint8).tobytes() + data[o + 64:])
             for o in sorted(int(o) for o in rng.integers(0, len(data) - 64, 8))]
    cases += [(f"zeros@{o}", data[:o] + bytes(64) + data[o + 64:]) for o in (0, len(data) // 2, len(data) - 64)]
    cases += [(f"truncated@{n}", data[:n]) for n in (1, 100, len(data) // 2, len(data) - 1)]
    return cases + [("empty", b"")]


def test_a_damaged_edited_or_foreign_onnx_is_refused_in_one_line(onnx_files, tmp_path):
    import onnx

    data = onnx_files["td3_bc"].read_bytes()
    model = onnx.load_from_string(data)
    assert model.SerializeToString() == data  # saved again unchanged: the same bytes, still served
    edited = onnx.load_from_string(data)  # the bounds widened with an ONNX tool and saved
    next(p for p in edited.metadata_props if p.key == "action_high").value = "1.0"
    added = onnx.load_from_string(data)  # an entry added: the hash entry no longer comes last
    added.metadata_props.add(key="note", value='"retuned"')
    del model.metadata_props[:]  # an ONNX model fdq did not export
    cases = damaged(data) + [("edited", edited.SerializeToString()), ("added", added.SerializeToString()),
                             ("foreign", model.SerializeToString())]
    for name, blob in cases:
        path = tmp_path / f"{name}.onnx"
        path.write_bytes(blob)
        with pytest.raises(PolicyFileError) as info:
            LoadedPolicy(path)
        message = str(info.value)
        assert "\n" not in message and str(path) in message, f"{name}: {message!r}"
    with pytest.raises(FileNotFoundError, match="nope.onnx does not exist"):
        LoadedPolicy(tmp_path / "nope.onnx")


def test_backends_follow_the_file(runs, onnx_files):
    with pytest.raises(ValueError, match="onnxruntime serves .onnx policies.*--format onnx"):
        LoadedPolicy(runs["td3_bc"] / "policy.pt2", backend="onnxruntime")
    with pytest.raises(ValueError, match="'numpy' runs .pt2 programs.*ONNX model"):
        LoadedPolicy(onnx_files["td3_bc"], backend="numpy")
    assert LoadedPolicy(onnx_files["td3_bc"], backend="onnxruntime").backend == "onnxruntime"


def test_fdq_export_errors_are_one_line_exit_2_and_write_nothing(runs, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:  # a format the file name contradicts: a usage error
        export_main([str(runs["td3_bc"]), "--format", "onnx", "--out", str(tmp_path / "p.pt2")])
    assert info.value.code == 2 and not (tmp_path / "p.pt2").exists()
    capsys.readouterr()
    assert export_main([str(tmp_path / "nope"), "--format", "onnx", "--out", str(tmp_path / "p.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope" in err and not (tmp_path / "p.onnx").exists()


def test_a_policy_that_draws_random_numbers_is_not_exported(tmp_path):
    """BCQ with policy_latents=fresh: ONNX Runtime's generator is not torch's, so no .onnx could agree."""
    algo = algorithm_class("bcq")(OBS_DIM, ACT_DIM, make_algo_config("bcq", {"hidden_sizes": (16, 16),
                                                                             "policy_latents": "fresh"}))
    normalizer = Normalizer.fit(tiny_dataset().observations)
    out = tmp_path / "fresh.onnx"
    with pytest.raises(OnnxExportError, match="random numbers.*policy_latents=fresh.*serve the .pt2") as info:
        export_policy(algo.actor, normalizer, out, {"act_dim": ACT_DIM})
    assert "\n" not in str(info.value) and not out.exists() and list(tmp_path.iterdir()) == []
    assert export_policy(algo.actor, normalizer, tmp_path / "fresh.pt2", {"act_dim": ACT_DIM}).exists()

