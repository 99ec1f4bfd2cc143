"""Task spec: the one YAML file per task that the sim, recorder, converter and policy node all read.

Why one file: what a deployed policy sees must be exactly what it was trained on. The spec names
every observation feature (topic, message type, field paths, order), the command (topic, type,
fields, bounds), the reward / success / episode signals and the control rate. It is validated on
load against the ROS 2 Jazzy message definitions (rosbags' typestore, so no ROS install is needed),
so a wrong field path or an unknown type is a clear error at start, never a crash mid-run.

Schema: docs/task_spec.md. Entry points: `load_task_spec(path_or_name)`, `parse_task_spec(dict)`.
This module finds and loads spec files and is where the spec's names are imported from; the parts
live in spec_types (the dataclasses), spec_parser (the checks, one parser per section) and
message_defs (the Jazzy message definitions).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import yaml

from fdq_core.data.robomimic_spec import spec_dirs
from fdq_core.safe_yaml import YamlBudgetError, load_yaml
from fdq_ros.spec.message_defs import TF_STATIC_TOPIC as TF_STATIC_TOPIC
from fdq_ros.spec.message_defs import TF_TOPIC as TF_TOPIC
from fdq_ros.spec.message_defs import TF_TYPE as TF_TYPE
from fdq_ros.spec.message_defs import TRANSFORM_FIELDS as TRANSFORM_FIELDS
from fdq_ros.spec.message_defs import TRANSFORM_TYPE as TRANSFORM_TYPE
from fdq_ros.spec.message_defs import has_header as has_header
from fdq_ros.spec.message_defs import has_stamps as has_stamps
from fdq_ros.spec.message_defs import known_message_types as known_message_types
from fdq_ros.spec.message_defs import parse_field_path, validate_field_path
from fdq_ros.spec.spec_parser import SCHEMA_VERSION as SCHEMA_VERSION
from fdq_ros.spec.spec_parser import parse_task_spec
from fdq_ros.spec.spec_types import (
    AlignmentSpec,
    CommandPart,
    CommandSpec,
    EnvSpec,
    FeatureSpec,
    RewardSpec,
    SignalSpec,
    TaskSpec,
    TaskSpecError,
    TfLayout,
    TopicLayout,
    TopicSpec,
)
from fdq_ros.spec.spec_types import TopicTiming as TopicTiming

__all__ = [
    "AlignmentSpec",
    "CommandPart",
    "CommandSpec",
    "EnvSpec",
    "FeatureSpec",
    "RewardSpec",
    "SignalSpec",
    "TaskSpec",
    "TaskSpecError",
    "TfLayout",
    "TopicLayout",
    "TopicSpec",
    "config_dirs",
    "find_task_spec",
    "load_task_spec",
    "parse_field_path",
    "parse_task_spec",
    "validate_field_path",
]

PACKAGE = "fdq_ros"


# --------------------------------------------------------------------------------------------
# Finding and loading files
# --------------------------------------------------------------------------------------------


def config_dirs() -> list[Path]:
    """Where task specs are looked up by name, first match wins.

    $FDQ_CONFIG_DIR, then config/ next to the package (source checkout / `pip install -e .`,
    which installs no data_files), then share/fdq_ros/config under each ament prefix and under
    sys.prefix (colcon / wheel installs).
    """
    return spec_dirs()  # one list, kept in fdq_core so fdq-train finds specs without ROS


def find_task_spec(path_or_name: str | os.PathLike) -> Path:
    """A spec file path from a path or a task name (`lift` -> config/lift.yaml)."""
    p = Path(path_or_name)
    looks_like_path = p.suffix in (".yaml", ".yml") or len(p.parts) > 1
    if p.is_file():
        return p
    if looks_like_path:
        raise TaskSpecError(f"task spec {p}: file not found -> check the path, or give a task name "
                            f"like 'lift' to look it up in {config_dirs()[1]}")
    tried = []
    for d in config_dirs():
        for ext in (".yaml", ".yml"):
            cand = d / f"{p.name}{ext}"
            tried.append(str(cand))
            if cand.is_file():
                return cand
    available = task_spec_names()
    raise TaskSpecError(f"task spec {str(path_or_name)!r}: no such task; looked in {', '.join(tried[::2])}"
                        f" -> use one of {available or '(none found)'} or give a path to a .yaml file")


def task_spec_names() -> list[str]:
    """The task names `load_task_spec` finds (the .yaml specs in config_dirs()), sorted."""
    return sorted({c.stem for d in config_dirs() if d.is_dir() for c in d.glob("*.yaml") if _looks_like_task_spec(c)})


def _looks_like_task_spec(path: Path) -> bool:
    try:
        data = load_yaml(path.read_text(), str(path))
    except Exception:  # noqa: BLE001 - just for listing
        return False
    return isinstance(data, dict) and "observation" in data and "command" in data


def load_task_spec(path_or_name: str | os.PathLike) -> TaskSpec:
    """Load and validate a task spec from a file path or a task name; raises TaskSpecError."""
    path = find_task_spec(path_or_name)
    try:
        data = load_yaml(path.read_text(), f"task spec {path}")
    except YamlBudgetError as exc:
        raise TaskSpecError(str(exc)) from None
    except yaml.YAMLError as exc:
        raise TaskSpecError(f"task spec {path}: not valid YAML: {exc} -> fix the syntax") from None
    except OSError as exc:
        raise TaskSpecError(f"task spec {path}: cannot read: {exc}") from None
    return parse_task_spec(data, source=str(path))


def with_reward_signal(spec: TaskSpec, signal: str) -> TaskSpec:
    """The spec with its reward taken from one of its named `signals` (e.g. the simulator's shaped
    reward), re-validated, so a dataset's embedded spec says which reward it was labelled with."""
    if signal not in spec.raw.get("signals", {}):
        raise TaskSpecError(f"task '{spec.name}' has no signal {signal!r}; it has {sorted(spec.signals)}")
    raw = copy.deepcopy(spec.raw)
    raw["reward"] = {"source": "topic", **raw["signals"][signal]}
    return parse_task_spec(raw, source=f"{spec.source} (reward: {signal})")
