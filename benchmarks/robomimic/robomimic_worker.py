"""The robomimic side of the side-by-side benchmark, run in its own virtual environment (robomimic
0.3.0, CPU torch, the stand-ins in stubs/ for the two modules it imports but low-dim runs never use).
Imports only robomimic, torch and numpy: never fdq.

    train: python robomimic_worker.py train --algo bcq --data FILE --steps 20000 --batch 256 --seed 0 --out DIR
        robomimic's template config for the algorithm (robomimic/exps/templates/<algo>.json), with the
        benchmark's data, steps, batch size and seed; rollouts, validation and robomimic's logging off
        (rollouts run in fdq's sim). The loop is robomimic's scripts/train.py: run_epoch of
        epoch_every_n_steps (100) gradient steps, on_epoch_end, until `steps`. Writes DIR/model.pth
        (robomimic's own checkpoint format, TrainUtils.save_model) and DIR/train.json.
    serve: python robomimic_worker.py serve --checkpoint DIR/model.pth --seed 0
        one JSON request per stdin line, one JSON answer per stdout line:
        {"reset": true} -> {"ok": true}   (RolloutPolicy.start_episode)
        {"obs": {"robot0_eef_pos": [...], ...}} -> {"action": [...]}
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "stubs"))

import numpy as np  # noqa: E402
import torch  # noqa: E402

ALGOS = ("bc", "filtered_bc", "bcq", "td3_bc", "iql", "iris")  # filtered_bc: bc.json on the file's mask/successful demos
LOW_DIM_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")  # bcq.json's


def template_config(algo: str, data: str, steps: int, batch: int, seed: int, out: Path):
    """robomimic's template config for `algo` with the benchmark's settings."""
    import robomimic
    from robomimic.config import config_factory

    name = "bc" if algo == "filtered_bc" else algo
    template = Path(robomimic.__file__).parent / "exps" / "templates" / f"{name}.json"
    config = config_factory(name)
    with config.values_unlocked():
        config.update(json.loads(template.read_text()))
        config.train.data = str(data)
        # td3_bc's template is written for D4RL's single "flat" key; every run reads Lift's low-dim keys.
        for modalities in _modalities(config.observation):
            modalities.low_dim = list(LOW_DIM_KEYS)
        config.train.output_dir = str(out)
        config.train.batch_size = batch
        config.train.seed = seed
        if algo == "filtered_bc":  # robomimic's "BC on the good data": its filter key of successful demos
            config.train.hdf5_filter_key = "successful"
        config.train.cuda = False
        if steps % config.experiment.epoch_every_n_steps:  # a short test run: epochs of 100 steps
            config.experiment.epoch_every_n_steps = 100
        config.train.num_epochs = steps // config.experiment.epoch_every_n_steps
        config.experiment.name = f"{algo}_seed{seed}"
        config.experiment.rollout.enabled = False
        config.experiment.validate = False
        config.experiment.render_video = False
        config.experiment.logging.log_tb = False
        config.experiment.logging.terminal_output_to_txt = False
        config.experiment.save.enabled = False
    config.lock()
    return config


def _modalities(observation):
    """The observation key groups of a config: `modalities.obs` for one network; IRIS's planner
    (obs and subgoal), value and actor each have their own (its template names Lift's keys in each;
    the actor's goal keys are the planner's subgoal keys, set by robomimic's IRIS itself)."""
    if "modalities" in observation:
        return [observation.modalities.obs]
    return [observation.value_planner.planner.modalities.obs, observation.value_planner.planner.modalities.subgoal,
            observation.value_planner.value.modalities.obs, observation.actor.modalities.obs]


def train(args: argparse.Namespace) -> int:
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    from robomimic.algo import algo_factory
    from torch.utils.data import DataLoader

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    config = template_config(args.algo, args.data, args.steps, args.batch, args.seed, out)
    if config.train.num_epochs * config.experiment.epoch_every_n_steps != args.steps:
        raise SystemExit(f"--steps must be a multiple of {config.experiment.epoch_every_n_steps}")
    np.random.seed(config.train.seed)
    torch.manual_seed(config.train.seed)
    torch.set_num_threads(args.threads)
    ObsUtils.initialize_obs_utils_with_config(config)
    env_meta = FileUtils.get_env_metadata_from_dataset(dataset_path=config.train.data)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=config.train.data,
                                                           all_obs_keys=config.all_obs_keys, verbose=False)
    model = algo_factory(algo_name=config.algo_name, config=config, obs_key_shapes=shape_meta["all_shapes"],
                         ac_dim=shape_meta["ac_dim"], device=torch.device("cpu"))
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    stats = trainset.get_obs_normalization_stats() if config.train.hdf5_normalize_obs else None
    if len(trainset) < config.train.batch_size:  # robomimic's loader drops the last short batch: none left
        raise SystemExit(f"robomimic_worker: {args.data} holds {len(trainset)} samples, fewer than the batch of "
                         f"{config.train.batch_size}: use a smaller --batch or a larger dataset")
    sampler = trainset.get_dataset_sampler()
    loader = DataLoader(dataset=trainset, sampler=sampler, batch_size=config.train.batch_size,
                        shuffle=(sampler is None), num_workers=config.train.num_data_workers, drop_last=True)
    t0 = time.perf_counter()
    log: dict = {}
    for epoch in range(1, config.train.num_epochs + 1):
        # obs_normalization_stats=None: 0.3.0's SequenceDataset already normalises every sample when
        # hdf5_normalize_obs is on (td3_bc's template), and normalising the batch again fails its shape
        # assert (robomimic fixed this double normalisation after 0.3.0, PR #81). The stats still go
        # into the checkpoint, so its RolloutPolicy normalises observations at deployment.
        log = TrainUtils.run_epoch(model=model, data_loader=loader, epoch=epoch,
                                   num_steps=config.experiment.epoch_every_n_steps, obs_normalization_stats=None)
        model.on_epoch_end(epoch)
        if epoch % 20 == 0:
            print(f"[robomimic {args.algo} seed {args.seed}] step {epoch * config.experiment.epoch_every_n_steps}"
                  f" loss {log.get('Loss', float('nan')):.4f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    seconds = time.perf_counter() - t0
    tmp = out / "model.pth.tmp"
    TrainUtils.save_model(model=model, config=config, env_meta=env_meta, shape_meta=shape_meta,
                          ckpt_path=str(tmp), obs_normalization_stats=stats)
    os.replace(tmp, out / "model.pth")
    summary = {"algo": args.algo, "seed": args.seed, "steps": args.steps, "batch": args.batch,
               "train_seconds": round(seconds, 1), "transitions": len(trainset),
               "final_log": {k: v for k, v in log.items() if isinstance(v, (int, float))},
               "config": json.loads(config.dump())}
    (out / "train.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


def serve(args: argparse.Namespace) -> int:
    out = sys.stdout
    sys.stdout = sys.stderr  # robomimic prints (from its import on); keep the answer channel clean
    import robomimic.utils.file_utils as FileUtils

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    policy, _ = FileUtils.policy_from_checkpoint(ckpt_path=args.checkpoint, device=torch.device("cpu"), verbose=False)
    for line in sys.stdin:
        request = json.loads(line)
        if request.get("reset"):
            policy.start_episode()
            answer: dict = {"ok": True}
        else:
            obs = {k: np.asarray(v, dtype=np.float32) for k, v in request["obs"].items()}
            answer = {"action": np.asarray(policy(ob=obs), dtype=np.float64).tolist()}
        out.write(json.dumps(answer) + "\n")
        out.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="robomimic side of the side-by-side benchmark")
    sub = p.add_subparsers(dest="mode", required=True)
    t = sub.add_parser("train")
    t.add_argument("--algo", choices=ALGOS, required=True)
    t.add_argument("--data", required=True)
    t.add_argument("--steps", type=int, default=20000)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--out", required=True)
    s = sub.add_parser("serve")
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    return train(args) if args.mode == "train" else serve(args)


if __name__ == "__main__":
    sys.exit(main())
