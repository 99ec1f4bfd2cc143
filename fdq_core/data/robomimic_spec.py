"""robomimic files read onto a task spec: robomimic's low-dim keys (`object`, ...) become the spec's
features, in the spec's order, so a policy trained on such a file carries the spec and deploys on it.

Why here and as plain data: fdq_core knows no ROS and does not parse specs (fdq_ros.spec does). What
the mapping needs of a spec is its YAML as data: the features' names and widths (`observation`), the
robosuite env it describes (`env`), and its `robomimic` block (robomimic key -> the features that key
holds, in order), which lives in the spec file beside the layout it maps onto (config/lift.yaml).
A spec is found as a file: a path, or a task name looked up in the same directories as fdq_ros.spec.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import yaml

from fdq_core.data.dataset import DatasetError, TransitionDataset
from fdq_core.safe_yaml import YamlBudgetError, load_yaml

ROBOMIMIC_BLOCK = "robomimic"  # the spec's key holding the mapping
SPEC_PACKAGE = "fdq_ros"  # whose share/<package>/config holds installed specs


@dataclass(frozen=True)
class SpecLayout:
    """What the mapping reads of a task spec (plain data, unvalidated beyond what it uses)."""

    name: str  # the task's name ("lift")
    source: str  # the file it came from, for messages
    data: dict[str, Any]  # the spec as loaded: embedded in the dataset and so in the policy
    features: tuple[tuple[str, int], ...]  # (feature name, width) in observation order
    robomimic: dict[str, list[str]]  # robomimic obs key -> spec features it holds, in order

    @classmethod
    def from_data(cls, data: Any, source: str) -> SpecLayout:
        if not isinstance(data, dict) or not isinstance(data.get("observation"), list):
            raise DatasetError(f"task spec {source}: not a task spec (no `observation` list)")
        features = tuple((str(f["name"]), len(f.get("fields") or [])) for f in data["observation"]
                         if isinstance(f, dict) and "name" in f)
        block = data.get(ROBOMIMIC_BLOCK)
        if not isinstance(block, dict) or not block:
            raise DatasetError(f"task spec {source}: has no `{ROBOMIMIC_BLOCK}` block mapping robomimic's keys "
                               "onto its features; add one (see config/lift.yaml) to train on robomimic files")
        mapping = {str(k): [str(n) for n in (v if isinstance(v, list) else [v])] for k, v in block.items()}
        return cls(str(data.get("name", Path(source).stem)), source, data, features, mapping)

    @property
    def feature_names(self) -> list[str]:
        """As fdq_ros.spec.TaskSpec names them: `name` for a 1-wide feature, else `name[i]`."""
        out: list[str] = []
        for name, width in self.features:
            out += [name] if width == 1 else [f"{name}[{i}]" for i in range(width)]
        return out

    @property
    def robomimic_columns(self) -> dict[str, np.ndarray]:
        """robomimic key -> the columns of the spec's observation it holds, in the block's order (how an
        observation splits into robomimic's keys, for writing its files or feeding its policies)."""
        width, starts, offset = dict(self.features), {}, 0
        for name, w in self.features:
            starts[name], offset = offset, offset + w
        return {key: np.concatenate([np.arange(starts[n], starts[n] + width[n]) for n in names]).astype(np.int64)
                for key, names in self.robomimic.items()}

    @property
    def env_name(self) -> str | None:
        env = self.data.get("env")
        return str(env["name"]) if isinstance(env, dict) and env.get("suite") == "robosuite" and env.get("name") \
            else None


def spec_dirs() -> list[Path]:
    """Where specs are looked up by name, first match wins: $FDQ_CONFIG_DIR, config/ of a source
    checkout, then share/fdq_ros/config under each ament prefix and sys.prefix (the same list as
    fdq_ros.spec.task_spec.config_dirs, which reads it from here)."""
    dirs: list[Path] = []
    if os.environ.get("FDQ_CONFIG_DIR"):
        dirs.append(Path(os.environ["FDQ_CONFIG_DIR"]))
    root = Path(__file__).resolve().parents[2]  # the folder holding fdq_core/ and fdq_ros/
    dirs += [root / "config", root / SPEC_PACKAGE / "config"]
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    dirs += [Path(p) / "share" / SPEC_PACKAGE / "config" for p in prefixes]
    out: list[Path] = []
    for d in dirs:
        if d not in out:
            out.append(d)
    return out


def _load(path: Path) -> SpecLayout:
    try:
        data = load_yaml(path.read_text(), f"task spec {path}")
    except (OSError, yaml.YAMLError, YamlBudgetError) as e:
        raise DatasetError(f"task spec {path}: cannot read it ({str(e).splitlines()[0]})") from None
    return SpecLayout.from_data(data, str(path))


def load_spec_layout(path_or_name: str | os.PathLike) -> SpecLayout:
    """A spec file by path, or by task name (`lift` -> config/lift.yaml)."""
    p = Path(path_or_name)
    if p.is_file():
        return _load(p)
    if p.suffix not in (".yaml", ".yml") and len(p.parts) == 1:
        for d in spec_dirs():
            for ext in (".yaml", ".yml"):
                if (d / f"{p.name}{ext}").is_file():
                    return _load(d / f"{p.name}{ext}")
    names = sorted({c.stem for d in spec_dirs() if d.is_dir() for c in d.glob("*.yaml")})
    raise DatasetError(f"task spec {str(path_or_name)!r}: no such file or task; known tasks: {names or '(none)'}")


def robomimic_env_name(path: str | os.PathLike) -> str | None:
    """The robosuite env a robomimic file was recorded in (data.attrs['env_args'] -> env_name), if it says."""
    try:
        with h5py.File(path, "r") as f:
            raw = f["data"].attrs.get("env_args") if "data" in f else None
    except OSError:
        return None
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        env_args = json.loads(raw) if isinstance(raw, str) else None
    except json.JSONDecodeError:
        return None
    name = env_args.get("env_name") if isinstance(env_args, dict) else None
    return str(name) if name else None


def spec_for_env(env_name: str) -> SpecLayout | None:
    """The first spec on the search path that describes robosuite env `env_name` and maps robomimic's keys."""
    for d in spec_dirs():
        for path in sorted(d.glob("*.yaml")) if d.is_dir() else []:
            try:
                layout = _load(path)
            except DatasetError:
                continue  # not a spec, or one without a robomimic block
            if layout.env_name == env_name:
                return layout
    return None


def check_fit(widths: dict[str, int], layout: SpecLayout, path: str | os.PathLike) -> None:
    """Raise DatasetError, in one line naming every key and width that differs, unless the file's
    robomimic keys (`widths`: key -> width) fill the spec's features exactly."""
    spec_width = dict(layout.features)
    problems = []
    owner: dict[str, str] = {}
    for key, names in layout.robomimic.items():
        unknown = [n for n in names if n not in spec_width]
        if unknown:
            problems.append(f"'{key}' maps to {unknown}, not features of the spec")
            continue
        for n in names:
            owner.setdefault(n, key)
        want = sum(spec_width[n] for n in names)
        if key in widths and widths[key] != want:
            problems.append(f"'{key}' is {widths[key]} wide in the file, the spec's {'+'.join(names)} take {want}")
    missing = [k for k in layout.robomimic if k not in widths]
    if missing:
        problems.append(f"the file lacks {missing}")
    unmapped = [n for n, _w in layout.features if n not in owner]
    if unmapped:
        problems.append(f"no robomimic key fills the spec's {unmapped}")
    if problems:
        raise DatasetError(f"{path} does not fit task spec {layout.name} ({layout.source}): " + "; ".join(problems)
                           + " -> give the spec this file was recorded for (--spec), or --spec none")


def map_onto_spec(dataset: TransitionDataset, widths: dict[str, int], layout: SpecLayout,
                  path: str | os.PathLike) -> TransitionDataset:
    """`dataset` as read with robomimic keys `widths` (key -> width, concatenated in that order)
    reordered into the spec's features, named as the spec names them, the spec in its attributes."""
    check_fit(widths, layout, path)
    spec_width = dict(layout.features)
    # Column of each spec feature in the file's concatenation (keys in `widths` order).
    start, where = 0, {}
    for key, width in widths.items():
        offset = start
        for n in layout.robomimic.get(key, []):
            where[n] = np.arange(offset, offset + spec_width[n])
            offset += spec_width[n]
        start += width
    index = np.concatenate([where[n] for n, _w in layout.features])
    attrs = {**dataset.attrs, "task_spec_dict": layout.data, "robomimic_spec": layout.name}
    return TransitionDataset(
        observations=dataset.observations[:, index], actions=dataset.actions, rewards=dataset.rewards,
        next_observations=dataset.next_observations[:, index], terminals=dataset.terminals,
        timeouts=dataset.timeouts, feature_names=layout.feature_names, attrs=attrs,
    )


def robomimic_widths(path: str | os.PathLike, keys: Sequence[str]) -> dict[str, int]:
    """Width of each of `keys` present in the file's first demo (absent keys left out)."""
    with h5py.File(path, "r") as f:
        demos = sorted((k for k in f["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
        if not demos:
            raise DatasetError(f"{path}: robomimic file has no data/demo_* groups")
        obs = f["data"][demos[0]]["obs"]
        return {k: int(np.prod(obs[k].shape[1:])) for k in keys if k in obs}


def is_robomimic_file(path: str | os.PathLike) -> bool:
    """robomimic's layout, detected as read_hdf5 does: a `data` group and no root `observations`."""
    try:
        with h5py.File(path, "r") as f:
            return "data" in f and isinstance(f["data"], h5py.Group) and "observations" not in f
    except OSError:
        return False


def read_with_spec(path: str | os.PathLike, spec: str | None) -> tuple[TransitionDataset, str]:
    """An HDF5 dataset as `fdq-train` trains on it, and a line saying which spec it was read onto ("" if
    none); fdq_core.data.formats.read_dataset adds the other formats.

    `spec`: a task name or spec file for a robomimic file; None: the spec of the robosuite env the
    file names in data.attrs['env_args'], if a known spec maps it; "none": robomimic's own key names,
    no spec (the policy then needs a task at deployment). Other files carry their own spec (or none)."""
    from fdq_core.data.hdf5 import read_hdf5, read_robomimic

    if not is_robomimic_file(path):
        if spec not in (None, "none"):
            raise DatasetError(f"--spec maps robomimic files onto a task spec; {path} is not one (a converted "
                               "dataset carries the spec it was converted with): drop --spec")
        return read_hdf5(path), ""
    if spec == "none":
        return read_hdf5(path), ""
    if spec is not None:
        layout, why = load_spec_layout(spec), "given"
    else:
        env = robomimic_env_name(path)
        found = spec_for_env(env) if env else None
        if found is None:
            return read_hdf5(path), ""
        layout, why = found, f"the file's env {env}"
    widths = robomimic_widths(path, list(layout.robomimic))
    check_fit(widths, layout, path)
    dataset = map_onto_spec(read_robomimic(path, list(widths)), widths, layout, path)
    return dataset, f"read robomimic keys {list(widths)} onto task spec {layout.name} ({layout.source}; {why})"



def write_robomimic(path: str | os.PathLike, dataset: TransitionDataset, layout: SpecLayout,
                    env_args: dict[str, Any] | None = None) -> Path:
    """`dataset` (in the spec's feature order) written in robomimic's layout, the inverse of
    read_with_spec: one data/demo_N group per episode (episodes end at terminals or timeouts) with
    obs/<key> and next_obs/<key> per robomimic key of the spec's block, actions, rewards and dones
    (the terminals), data.attrs env_args (JSON; default: the spec's robosuite env) and total, and
    mask/successful and mask/failed (robomimic's filter keys: which demos end in a terminal). So one
    file trains robomimic and fdq alike, for side-by-side runs on the same transitions."""
    from fdq_core.atomic import atomic_path

    spec_width = dict(layout.features)
    check_fit({k: sum(spec_width.get(n, 0) for n in names) for k, names in layout.robomimic.items()}, layout, path)
    if dataset.obs_dim != sum(spec_width.values()):
        raise DatasetError(f"{path}: the dataset's observations are {dataset.obs_dim} wide, task spec "
                           f"{layout.name}'s features {sum(spec_width.values())}")
    columns = layout.robomimic_columns
    ends = np.nonzero(dataset.terminals | dataset.timeouts)[0]
    if len(ends) == 0 or ends[-1] != len(dataset) - 1:
        ends = np.append(ends, len(dataset) - 1)  # an open last episode: a demo cut at its end
    if env_args is None:
        env = layout.data.get("env") or {}
        env_args = {"env_name": layout.env_name, "type": 1,  # robomimic's EnvType.ROBOSUITE_TYPE
                    "env_kwargs": {"robots": env.get("robot"), "control_freq": layout.data.get("control_rate_hz"),
                                   "horizon": layout.data.get("horizon"), "reward_shaping": False}}
    success: list[str] = []
    failed: list[str] = []
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        start = 0
        for i, end in enumerate(ends):
            rows = slice(start, int(end) + 1)
            demo = data.create_group(f"demo_{i}")
            for group, array in (("obs", dataset.observations), ("next_obs", dataset.next_observations)):
                g = demo.create_group(group)
                for key, cols in columns.items():
                    g.create_dataset(key, data=array[rows][:, cols])
            demo.create_dataset("actions", data=dataset.actions[rows])
            demo.create_dataset("rewards", data=dataset.rewards[rows])
            demo.create_dataset("dones", data=dataset.terminals[rows].astype(np.int64))
            demo.attrs["num_samples"] = int(end) + 1 - start
            (success if dataset.terminals[end] else failed).append(f"demo_{i}")
            start = int(end) + 1
        data.attrs["total"] = len(dataset)
        data.attrs["env_args"] = json.dumps(env_args)
        mask = f.create_group("mask")
        for name, demos in (("successful", success), ("failed", failed)):
            mask.create_dataset(name, data=np.array(demos, dtype="S"))
    return Path(path)
