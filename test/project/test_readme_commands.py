"""The README's "Using it" table runs as printed, at toy budgets (issue 42), so that no row can fail as
printed again.

Every command of the table's two columns (the plain CLI, and the ROS 2 one where it holds a command)
runs as a subprocess, its console script (or `python -m ...` where the row says so), in a temp working
directory: bags/ holds links to the shipped bags and gets what the rows record, config/ is the
repository's. The rows run in the order the table implies (collect -> inspect -> convert -> train ->
export -> evaluate -> rank -> study, the locomotion rows on their own), two at a time (the machine has
2 cores; never two that talk over the sim's topics at once), and each must exit 0 and write what it
says it writes. The cells that are only a node's name run as that node's process: sim_arm, behavior
and recorder together (a recorded closed loop), the policy node briefly on its own (it loads its
policy and stops cleanly on SIGINT); the bring-up rows run it in the loop. Only budgets are overridden (BUDGETS: the value of a flag or ROS parameter the row
already has, or a budget flag the tool takes, appended), never a command's shape; placeholders
(BAG..., runs/x, run.yaml, lift_mg.hdf5, `...`) get concrete values (Step.fill, Step.expand,
Step.prepare). A cell of the table that is neither run (STEPS) nor listed with its reason (NOT_RUN)
fails, and so does an entry here whose cell left the README: the README and this test cannot drift
apart. The commands written in docs/*.md (code blocks and inline) and in the README's prose are
checked cheaply: each names a console script of setup.py (or a module that exists), each --flag it
uses is in that tool's --help, each `-p name:=` a parameter of that node.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import importlib
import io
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from fdq_ros.nodes.runtime import child_env

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
LANES = 2  # commands run at once
TIMEOUT_S = 300  # per command

# --- the table, as the README prints it ------------------------------------------------------------

# Each non-empty cell of the plain-CLI and ROS 2 columns, by an id the steps use. A cell whose text
# changes is a new cell: run it (a Step) or list it (NOT_RUN).
CELLS = {
    "sim_arm": "`sim_arm`",
    "behavior": "`behavior`",
    "recorder": "`recorder`",
    "collect": "`fdq-collect --task lift --episodes-per-level 8 --out bags/x`",
    "inspect": "`fdq-inspect BAG... --spec-out draft.yaml`",
    "convert": "`fdq-convert BAG... --spec lift --out data/lift.hdf5`",
    "bag_to_dataset": "`bag_to_dataset`",
    "train": "`fdq-train --dataset data/lift.hdf5 --algo td3_bc --pretrain-rate 0.1 --steps 100000 --out runs/x` "
             "(a robomimic file: `--dataset lift_mg.hdf5 [--spec lift]`)",
    "trainer": "`trainer --ros-args --params-file config/trainer.yaml`",
    "config": "`fdq-train --config run.yaml --out runs/x`",
    "train_eval": "`fdq-train ... --eval lift --eval-interval 10000 --eval-episodes 20`",
    "trainer_eval": "`trainer` with `eval_interval` and `eval_episodes`",
    "export": "`fdq-train ... --keep-checkpoints 10000 20000`, then `fdq-export runs/x --step 10000 --out p10k.pt2`",
    "policy": "`policy`",
    "bringup": "`python -m fdq_ros.nodes.bringup sim_arm policy recorder --ros-args --params-file config/bringup.yaml`",
    "bringup_ros": "`bringup sim_arm policy recorder --ros-args --params-file ...`",
    "evaluate": "`fdq-evaluate --policy runs/x/policy.pt2 --task lift --episodes 50 --out runs/x/eval`",
    "evaluate_ros": "`evaluate`",
    "rank": "`fdq-rank --dataset data/lift.hdf5 --run runs/vanilla --run runs/pretrained`",
    "study": "`fdq-study run --dataset sparse=data/lift.hdf5 --out runs/study` then "
             "`fdq-study report --root runs/study --out results/x`",
    "train_online": "`fdq-train-online --env hopper --algo sac --pretrain random --steps 100000 --out runs/h`",
    "d4rl": "`fdq-d4rl-data --run runs/h --out data/hopper`",
    "minari": "`fdq-minari save data/hopper/hopper-medium.hdf5 --id fdq/hopper/medium-v0`, then "
              "`fdq-train --dataset fdq/hopper/medium-v0 --algo iql --eval dataset --out runs/m`",
    "lerobot": "`fdq-lerobot save data/lift.hdf5 --out data/lift_lerobot`, then "
               "`fdq-train --dataset data/lift_lerobot --algo iql --eval lift --out runs/lr`",
    "online_study": "`fdq-online-study run --envs hopper --out runs/online`",
    "monitor": "`fdq-monitor-study --run runs/x --dataset data/lift.hdf5 --task lift --out runs/monitor`",
}

# Cells not run, with the reason (hours, a GPU, a download): none at present, every row runs at a toy
# budget. A row added to the table that cannot run goes here, with its reason.
NOT_RUN: dict[str, str] = {}

# The budgets, per tool: the value of a flag (or a ROS parameter: a name without dashes, set with -p
# after --ros-args; `node:name` for one node of a bring-up) the row has is replaced, a missing one
# appended. A (value, flag) pair is set only where the command has that flag.
TRAIN_EVAL = "--eval"
BUDGETS: dict[str, dict[str, str | tuple[str, str]]] = {
    "fdq-collect": {"--episodes-per-level": "1", "--horizon": "20"},
    "fdq-train": {"--steps": "20", "--eval-interval": ("10", TRAIN_EVAL), "--eval-episodes": ("1", TRAIN_EVAL),
                  "--eval-horizon": ("20", TRAIN_EVAL), "--keep-checkpoints": ("10 20", "--keep-checkpoints")},
    "fdq-export": {"--step": ("10", "--step")},
    "trainer": {"total_steps": "20", "eval_episodes": "1", "eval_horizon": "20", "eval_interval": "10"},
    "bringup": {"sim_arm:max_episodes": "1", "sim_arm:horizon": "20"},
    "sim_arm": {"max_episodes": "1", "horizon": "20"},
    "fdq-evaluate": {"--episodes": "1", "--horizon": "20"},
    "evaluate": {"episodes": "1", "horizon": "20"},
    # the grid cut to one algorithm, fraction and seed (vanilla and pretrained stay); one run at a time,
    # as the test runs another command beside it
    "fdq-study run": {"--steps": "20", "--eval-episodes": "1", "--eval-interval": "10", "--eval-horizon": "20",
                      "--algos": "td3_bc", "--fractions": "1", "--seeds": "0", "--workers": "1"},
    # online: the random-action start must hold one batch (256) before any update
    "fdq-train-online": {"--steps": "300", "--start-steps": "256", "--eval-episodes": "1"},
    "fdq-d4rl-data": {"--size": "50", "--reference-episodes": "1"},
    "fdq-online-study run": {"--steps": "300", "--start-steps": "256", "--eval-episodes": "1", "--seeds": "0",
                             "--workers": "1"},
    "fdq-monitor-study": {"--episodes": "2", "--horizon": "20", "--bootstrap": "10"},
}
# The tools run with no budget: their work is bounded by their input (a bag, a dataset, a run), or they
# are nodes that run until stopped.
NO_BUDGET = ("fdq-inspect", "fdq-convert", "bag_to_dataset", "fdq-rank", "fdq-minari save", "fdq-lerobot save",
             "fdq-study report", "policy")
SUBCOMMAND_TOOLS = ("fdq-study", "fdq-online-study", "fdq-minari", "fdq-lerobot")


@functools.cache
def console_scripts() -> dict[str, str]:
    """setup.py's CONSOLE_SCRIPTS: name -> module:function."""
    for node in ast.walk(ast.parse((REPO / "setup.py").read_text())):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "CONSOLE_SCRIPTS":
            return dict(tuple(part.strip() for part in e.split("=")) for e in ast.literal_eval(node.value))
    raise AssertionError("setup.py has no CONSOLE_SCRIPTS")


def table_cells() -> list[str]:
    """The plain-CLI and ROS 2 cells of the README's "Using it" table, non-empty, in table order."""
    section = README.read_text().split("## Using it\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    assert len(rows) > 2 and rows[0].startswith("| what | plain CLI | ROS 2"), "the Using it table moved"
    out = []
    for line in rows[2:]:
        cells = split_row(line)
        assert len(cells) == 3, f"a row of the Using it table is not 3 cells: {line}"
        out += [c for c in cells[1:] if c]
    return out


def split_row(line: str) -> list[str]:
    """A markdown table row's cells (a | inside backticks stays)."""
    cells, current, code = [], "", False
    for ch in line.strip()[1:-1]:
        code ^= ch == "`"
        if ch == "|" and not code:
            cells.append(current.strip())
            current = ""
        else:
            current += ch
    return [*cells, current.strip()]


def spans(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def is_command(span: str, scripts: dict[str, str]) -> bool:
    """A span that runs something (an executable, `python -m`) or varies the command before it (--flags)."""
    first = span.split()[0]
    return first in scripts or first == "python" or first.startswith("--")


def command_words(span: str) -> list[str]:
    """The words of a printed command, its optional [...] parts left out."""
    return shlex.split(re.sub(r"\s*\[[^\]]*\]", "", span))


# --- the runs -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Step:
    """One command run: the (cell, index of the backticked command in it) it runs first; more cells
    where the same run realises them. A name-only cell (a node) runs with `args`, its required inputs."""

    name: str
    cells: tuple[tuple[str, int], ...]
    fill: dict[str, tuple[str, ...]] = field(default_factory=dict)  # placeholder word (or path prefix) -> words
    expand: str = ""  # `...` in the command: that step's printed command
    variant: str = ""  # the cell's span is a variant (flags) of that step's printed command
    args: tuple[str, ...] = ()
    expect: tuple[str, ...] = ()  # paths it must write (relative to the working directory)
    needs: tuple[str, ...] = ()  # steps that must have succeeded
    after: tuple[str, ...] = ()  # steps that must have ended (whatever the outcome)
    ros: bool = False  # talks over the sim's topics (the test's ROS domain): never beside another such step
    prepare: Callable[[Path], None] | None = None
    check: Callable[[Path, str], str | None] | None = None  # (workdir, output) -> a failure, or None
    runner: Callable[[Step, Path], tuple[list[list[str]], str | None]] | None = None  # several processes


def place_policy(workdir: Path) -> None:
    """config/bringup.yaml's policy (runs/main/pretrained/train/policy.pt2): the trained toy policy."""
    target = workdir / "runs/main/pretrained/train/policy.pt2"
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(workdir / "runs/x/policy.pt2", target)


def keep_first_bringup_bag(workdir: Path) -> None:
    """The recorder refuses an existing bag: the first bring-up's is kept under another name."""
    place_policy(workdir)
    if (workdir / "bags/bringup_run").exists():
        (workdir / "bags/bringup_run").rename(workdir / "bags/bringup_run_python")


def vanilla_run_yaml(workdir: Path) -> None:
    """run.yaml: a run's own config.yaml (runs/x's), made vanilla, so that it also gives fdq-rank its
    runs/vanilla."""
    text = (workdir / "runs/x/config.yaml").read_text()
    assert "pretrain_rate: 0.1" in text
    (workdir / "run.yaml").write_text(text.replace("pretrain_rate: 0.1", "pretrain_rate: 0.0"))


def robomimic_file(workdir: Path) -> None:
    """lift_mg.hdf5: the converted dataset in robomimic's layout (what robomimic's lift/mg file holds)."""
    from fdq_core.data import read_hdf5
    from fdq_core.data.robomimic_spec import load_spec_layout, write_robomimic

    write_robomimic(workdir / "lift_mg.hdf5", read_hdf5(workdir / "data/lift.hdf5"), load_spec_layout("lift"))


def eval_curve(run: str, steps: tuple[int, ...]) -> Callable[[Path, str], str | None]:
    """The run's metrics.csv has an evaluation (eval/success_rate) at each of `steps`: a curve."""
    def check(workdir: Path, _output: str) -> str | None:
        rows = (workdir / run / "metrics.csv").read_text().splitlines()
        found = {int(r.split(",")[0]) for r in rows if ",eval/success_rate," in r}
        return None if set(steps) <= found else f"{run}/metrics.csv: eval/success_rate at steps {sorted(found)}, " \
                                                f"not at each of {list(steps)}"
    return check


def says(*words: str) -> Callable[[Path, str], str | None]:
    def check(_workdir: Path, output: str) -> str | None:
        missing = [w for w in words if w not in output]
        return f"its output does not name {missing}" if missing else None
    return check


def vanilla_config(workdir: Path, _output: str) -> str | None:
    text = (workdir / "runs/vanilla/config.yaml").read_text()
    return None if "pretrain_rate: 0.0" in text else "runs/vanilla/config.yaml is not run.yaml's (pretrain_rate 0)"


def collection_nodes(step: Step, workdir: Path) -> tuple[list[list[str]], str | None]:
    """sim_arm, behavior and recorder as three processes (three `ros2 run`s): the recorder and the
    behaviour node first; the sim arm, started last, waits for both (wait_for_subscribers:=2: a
    listener on every observation topic from each), runs its budget
    and ends; the other two are stopped with SIGINT and must exit 0; the recorder's bag must be there."""
    before = set((workdir / "bags").iterdir())
    sim = realise(step, "sim_arm") + ["-p", "wait_for_subscribers:=2"]
    commands = [realise(step, "recorder"), realise(step, "behavior"), sim]
    failure = run_together(workdir, commands[:2], sim, step.name)
    if failure is None:
        bags = [p for p in set((workdir / "bags").iterdir()) - before if (p / "metadata.yaml").is_file()]
        failure = None if bags else "the recorder wrote no bag under bags/"
    return commands, failure


def policy_node(step: Step, workdir: Path) -> tuple[list[list[str]], str | None]:
    """The policy node alone, briefly: it must load runs/x's policy and say what it serves, then stop on
    SIGINT with exit 0 (beside a sim arm, as two programs: test/sim/test_sim_arm.py; the bring-up rows
    run the closed loop with the recorder)."""
    policy = realise(step, "policy", ("--ros-args", "-p", "policy:=runs/x/policy.pt2"))
    logs = workdir / "logs"
    logs.mkdir(exist_ok=True)
    log_path = logs / f"{step.name}.log"
    with log_path.open("w") as log:
        proc = start(policy, workdir, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while proc.poll() is None and "[policy]: policy runs/x/policy.pt2" not in log_path.read_text() \
                and time.monotonic() < deadline:
            time.sleep(0.2)
        up = proc.poll() is None and "[policy]: policy runs/x/policy.pt2" in log_path.read_text()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        code, _ = finish(proc, 30)
    text = log_path.read_text()
    if not up:
        return [policy], f"`{shlex.join(policy)}` never said it serves the policy (exit {code}):\n{text[-2500:]}"
    return [policy], outcome(policy, code, text, 30)


STEPS = [
    Step("convert", (("convert", 0),), fill={"BAG...": ("bags/lift_mg_a", "bags/lift_mg_b")},
         expect=("data/lift.hdf5",)),
    Step("train", (("train", 0),), needs=("convert",),
         expect=tuple(f"runs/x/{f}" for f in ("config.yaml", "checkpoint.pt", "metrics.csv", "policy.pt2",
                                              "monitor.pt2", "summary.json", "learning_curve.png"))),
    Step("collect", (("collect", 0),), ros=True, expect=("bags/x/metadata.yaml",)),
    Step("inspect", (("inspect", 0),), fill={"BAG...": ("bags/x",)}, needs=("collect",), expect=("draft.yaml",)),
    Step("bag_to_dataset", (("bag_to_dataset", 0),), needs=("collect",), expect=("data/x.hdf5",),
         args=("--ros-args", "-p", "bags:=[bags/x]", "-p", "spec:=lift", "-p", "out:=data/x.hdf5")),
    Step("bringup", (("bringup", 0),), ros=True, needs=("train",), prepare=place_policy,
         expect=("bags/bringup_run/metadata.yaml",), check=says("1 episodes done")),
    Step("bringup_ros", (("bringup_ros", 0),), fill={"...": ("config/bringup.yaml",)}, ros=True, needs=("train",),
         after=("bringup",), prepare=keep_first_bringup_bag,
         expect=("bags/bringup_run/metadata.yaml",), check=says("1 episodes done")),
    Step("evaluate", (("evaluate", 0),), ros=True, needs=("train",),
         expect=("runs/x/eval/eval_info.json", "runs/x/eval/eval.png")),
    Step("policy_node", (("policy", 0),), ros=True, needs=("train",), runner=policy_node),
    Step("collection_nodes", (("sim_arm", 0), ("behavior", 0), ("recorder", 0)), ros=True,
         runner=collection_nodes),
    Step("config", (("config", 0),), fill={"runs/x": ("runs/vanilla",)}, needs=("train",),
         prepare=vanilla_run_yaml, expect=("runs/vanilla/policy.pt2",), check=vanilla_config),
    Step("evaluate_ros", (("evaluate_ros", 0),), ros=True, needs=("config",),
         args=("--ros-args", "-p", "policy:=runs/vanilla/policy.pt2"), expect=("runs/vanilla/eval/eval_info.json",)),
    Step("train_eval", (("train_eval", 0),), expand="train", fill={"runs/x": ("runs/x_eval",)}, needs=("convert",),
         expect=("runs/x_eval/policy.pt2", "runs/x_eval/policy_best.pt2"),
         check=eval_curve("runs/x_eval", (10, 20))),
    Step("train_export", (("export", 0),), expand="train", fill={"runs/x": ("runs/x_export",)}, needs=("convert",),
         expect=("runs/x_export/checkpoints/step_10.pt", "runs/x_export/checkpoints/step_20.pt")),
    Step("export", (("export", 1),), fill={"runs/x": ("runs/x_export",)}, needs=("train_export",),
         expect=("p10k.pt2",)),
    Step("robomimic", (("train", 1),), variant="train", fill={"runs/x": ("runs/x_robomimic",)},
         needs=("convert",), prepare=robomimic_file, expect=("runs/x_robomimic/policy.pt2",)),
    Step("rank", (("rank", 0),), fill={"runs/pretrained": ("runs/x",)}, needs=("train", "config"),
         check=says("runs/vanilla", "runs/x")),
    Step("study", (("study", 0),), needs=("convert",), expect=("runs/study/report/results.json",)),
    Step("study_report", (("study", 1),), needs=("study",),
         expect=tuple(f"results/x/{f}" for f in ("results.json", "results.md", "success_by_algorithm.png"))),
    Step("monitor", (("monitor", 0),), needs=("train",),
         expect=("runs/monitor/detection.json", "runs/monitor/detection.md")),
    # config/trainer.yaml converts the shipped bags itself and sets eval_episodes: the run also gives
    # the success curve of the "with eval_interval" cell (eval_interval:=10 -> points at 10 and 20)
    Step("trainer", (("trainer", 0), ("trainer_eval", 0)),
         expect=("runs/trainer/dataset.hdf5", "runs/trainer/policy.pt2"), check=eval_curve("runs/trainer", (10, 20))),
    Step("train_online", (("train_online", 0),), expect=("runs/h/summary.json", "runs/h/policy.pt2")),
    Step("d4rl", (("d4rl", 0),), needs=("train_online",),
         expect=("data/hopper/recipe.json",) + tuple(f"data/hopper/hopper-{k}.hdf5" for k in
                                                     ("random", "medium", "medium-replay", "expert", "medium-expert"))),
    Step("online_study", (("online_study", 0),), expect=("runs/online/report/results.json",)),
    # Minari's datasets folder is the working directory's minari/ ($MINARI_DATASETS_PATH, set by `start`)
    Step("minari_save", (("minari", 0),), needs=("d4rl",), expect=("minari/fdq/hopper/medium-v0/data/metadata.json",)),
    Step("minari_train", (("minari", 1),), needs=("minari_save",), expect=("runs/m/policy.pt2",),
         check=says("read Minari dataset fdq/hopper/medium-v0", '"eval/return_mean"')),
    Step("lerobot_save", (("lerobot", 0),), needs=("convert",), expect=("data/lift_lerobot/meta/info.json",)),
    Step("lerobot_train", (("lerobot", 1),), needs=("lerobot_save",), expect=("runs/lr/policy.pt2",),
         check=says("read LeRobot dataset data/lift_lerobot", '"eval/success_rate"')),
]
BY_NAME = {s.name: s for s in STEPS}


def printed(step: Step) -> list[str]:
    """The step's command as the README prints it (placeholders still in it, no budgets)."""
    cell, index = step.cells[0]
    words = command_words(spans(CELLS[cell])[index])
    if step.variant:
        base = printed(BY_NAME[step.variant])
        for flag, value in zip(words[::2], words[1::2], strict=True):
            base = set_flag(base, flag, [value])
        words = base
    if step.expand:
        assert "..." in words, f"{step.name}: no `...` for {step.expand}'s command"
        at = words.index("...")
        words = words[:at] + printed(BY_NAME[step.expand])[1:] + words[at + 1:]
    return words + list(step.args)


def realise(step: Step, cell: str | None = None, args: tuple[str, ...] = ()) -> list[str]:
    """The words run: the printed command (of `cell`, one of the step's, else the step's own), its
    placeholders filled, its budgets set."""
    if cell is None:
        words = printed(step)
    else:
        index = dict(step.cells)[cell]
        words = command_words(spans(CELLS[cell])[index]) + list(args)
    return with_budgets(fill(words, step.fill))


def fill(words: list[str], mapping: dict[str, tuple[str, ...]]) -> list[str]:
    out: list[str] = []
    for word in words:
        if word in mapping:
            out += mapping[word]
            continue
        prefix = next((k for k in mapping if word.startswith(k + "/")), None)
        out.append(mapping[prefix][0] + word[len(prefix):] if prefix else word)
    return out


def tool_of(words: list[str]) -> str:
    """The tool a command runs, as BUDGETS names it (`fdq-study run`; `python -m M`: M's console script)."""
    if words[:2] == ["python", "-m"]:
        by_module = {target.split(":")[0]: name for name, target in console_scripts().items()}
        name, rest = by_module[words[2]], words[3:]
    else:
        name, rest = words[0], words[1:]
    return f"{name} {rest[0]}" if name in SUBCOMMAND_TOOLS and rest and not rest[0].startswith("-") else name


def with_budgets(words: list[str]) -> list[str]:
    words = list(words)
    for key, budget in BUDGETS.get(tool_of(words), {}).items():
        value, only_with = (budget, None) if isinstance(budget, str) else budget
        if only_with and only_with not in words:
            continue
        words = set_flag(words, key, value.split()) if key.startswith("-") else set_parameter(words, key, value)
    return words


def set_flag(words: list[str], flag: str, values: list[str]) -> list[str]:
    """`flag values` in place of the flag's value(s) (the words up to the next flag), or added before
    --ros-args / at the end."""
    end = words.index("--ros-args") if "--ros-args" in words else len(words)
    if flag in words[:end]:
        at = words.index(flag)
        stop = at + 1
        while stop < end and not words[stop].startswith("-"):
            stop += 1
        return words[:at + 1] + values + words[stop:]
    return words[:end] + [flag, *values] + words[end:]


def set_parameter(words: list[str], name: str, value: str) -> list[str]:
    """`-p name:=value` after --ros-args: the value of one given replaced, else appended (after a
    --params-file, which it overrides)."""
    words = words if "--ros-args" in words else [*words, "--ros-args"]
    for i, word in enumerate(words[:-1]):
        if word == "-p" and words[i + 1].startswith(f"{name}:="):
            return words[:i + 1] + [f"{name}:={value}"] + words[i + 2:]
    return [*words, "-p", f"{name}:={value}"]


# --- running them ---------------------------------------------------------------------------------

LIVE: set[subprocess.Popen] = set()  # what this test started and has not reaped (killed at the end)
LIVE_LOCK = threading.Lock()


def argv_of(words: list[str]) -> list[str]:
    if words[0] == "python":
        return [sys.executable, *words[1:]]
    script = Path(sys.executable).parent / words[0]
    found = str(script) if script.exists() else shutil.which(words[0])
    assert found, f"{words[0]}: no such console script next to {sys.executable} or on PATH (pip install -e .)"
    return [found, *words[1:]]


def start(words: list[str], workdir: Path, **kwargs) -> subprocess.Popen:
    # a Minari dataset a row saves goes to the working directory, never the user's ~/.minari
    env = {**child_env(), "MINARI_DATASETS_PATH": str(workdir / "minari")}
    proc = subprocess.Popen(argv_of(words), cwd=workdir, env=env, stdin=subprocess.DEVNULL, text=True, **kwargs)
    with LIVE_LOCK:
        LIVE.add(proc)
    return proc


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int | None, str]:
    """Wait for the process; its exit code (None: it ran past `timeout` and was killed) and output."""
    try:
        out, err = proc.communicate(timeout=timeout)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        code = None
    with LIVE_LOCK:
        LIVE.discard(proc)
    return code, (out or "") + (err or "")


def outcome(words: list[str], code: int | None, output: str, timeout: float) -> str | None:
    if code == 0:
        return None
    what = f"ran past {timeout:.0f} s" if code is None else f"exited {code}"
    return f"`{shlex.join(words)}` {what}:\n{output[-2500:]}"


def run_together(workdir: Path, background: list[list[str]], last: list[str], name: str) -> str | None:
    """Start `background`, then run `last` to its end; then SIGINT each background process, which must
    exit 0 (a node stops on SIGINT through rclpy)."""
    logs = workdir / "logs"
    logs.mkdir(exist_ok=True)
    procs = []
    for i, words in enumerate(background):
        log = (logs / f"{name}_{i}_{words[0]}.log").open("w")
        procs.append((words, start(words, workdir, stdout=log, stderr=subprocess.STDOUT), log))
    failures = []
    try:
        code, output = finish(start(last, workdir, stdout=subprocess.PIPE, stderr=subprocess.PIPE), 180)
        failures.append(outcome(last, code, output, 180))
    finally:
        for _, proc, _ in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for words, proc, log in procs:
            code, _ = finish(proc, 30)
            log.close()
            failure = outcome(words, code, Path(log.name).read_text(), 30)
            failures.append(f"stopped with SIGINT: {failure}" if failure else None)
    return "\n".join(f for f in failures if f) or None


def execute(step: Step, workdir: Path) -> tuple[str, str | None]:
    """Run one step: (what ran, a failure or None)."""
    try:
        if step.prepare is not None:
            step.prepare(workdir)
        if step.runner is not None:
            commands, failure = step.runner(step, workdir)
            return " & ".join(shlex.join(c) for c in commands), failure
        words = realise(step)
        code, output = finish(start(words, workdir, stdout=subprocess.PIPE, stderr=subprocess.PIPE), TIMEOUT_S)
        failure = outcome(words, code, output, TIMEOUT_S)
        if failure is None:
            missing = [p for p in step.expect if not (workdir / p).exists()]
            failure = f"`{shlex.join(words)}` exited 0 but did not write {missing}" if missing else None
        if failure is None and step.check is not None:
            failure = step.check(workdir, output)
            failure = f"`{shlex.join(words)}`: {failure}" if failure else None
        return shlex.join(words), failure
    except Exception as exc:  # a prepare or check that broke: reported with the rest
        return step.name, f"{step.name}: {type(exc).__name__}: {exc}"


def run_steps(steps: list[Step], workdir: Path) -> dict[str, tuple[str, str | None, float]]:
    """Each step once its `needs` succeeded and its `after` ended, LANES at a time, in list order
    among those ready, one `ros` step at a time; {name: (what ran, failure, seconds)}."""
    names = {s.name for s in steps}
    assert all(set(s.needs + s.after) <= names for s in steps), "a step waits for one that is not there"
    results: dict[str, tuple[str, str | None, float]] = {}
    pending = list(steps)
    cond = threading.Condition()
    ros_busy = [False]

    def ready(step: Step) -> bool:
        return all(d in results for d in step.needs + step.after) and not (step.ros and ros_busy[0])

    def worker() -> None:
        while True:
            with cond:
                while pending and not any(ready(s) for s in pending):
                    cond.wait()
                if not pending:
                    return
                step = next(s for s in pending if ready(s))
                pending.remove(step)
                failed = [d for d in step.needs if results[d][1] is not None]
                if failed:
                    results[step.name] = (step.name, f"{step.name}: not run, it needs {failed}", 0.0)
                    cond.notify_all()
                    continue
                ros_busy[0] |= step.ros
            t0 = time.monotonic()
            ran, failure = execute(step, workdir)
            with cond:
                results[step.name] = (ran, failure, time.monotonic() - t0)
                ros_busy[0] &= not step.ros
                cond.notify_all()

    threads = [threading.Thread(target=worker, name=f"readme-lane-{i}", daemon=True) for i in range(LANES)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results


# --- the tests ------------------------------------------------------------------------------------

def test_every_cell_of_the_table_is_run_or_listed():
    """A new or changed cell of the table, or an entry here whose cell left it, fails: the README and
    this test cannot drift apart."""
    scripts = console_scripts()
    readme = table_cells()
    known = set(CELLS.values())
    assert not set(readme) - known, ("cells of the README's Using it table that this test neither runs nor "
                                     f"lists (add a Step or a NOT_RUN entry): {sorted(set(readme) - known)}")
    assert not known - set(readme), f"cells here that the README no longer has: {sorted(known - set(readme))}"
    run = {(cell, index) for step in STEPS for cell, index in step.cells}
    for cell_id, text in CELLS.items():
        commands = {i for i, span in enumerate(spans(text)) if is_command(span, scripts)}
        assert commands, f"cell {cell_id} holds no command: {text}"
        if cell_id in NOT_RUN:
            assert not {i for c, i in run if c == cell_id}, f"cell {cell_id} is both run and listed as not run"
            continue
        unrun = sorted(commands - {i for c, i in run if c == cell_id})
        assert not unrun, f"cell {cell_id}: commands {[spans(text)[i] for i in unrun]} are neither run nor listed"
    assert set(NOT_RUN) <= set(CELLS) and all(NOT_RUN.values()), "every NOT_RUN entry is a cell with a reason"
    for step in STEPS:  # what the steps depend on exists, so the run cannot wait forever
        assert set(step.needs + step.after + (step.expand, step.variant)) - {""} <= set(BY_NAME), step.name
        tool = tool_of(realise(step))
        assert tool in BUDGETS or tool in NO_BUDGET, f"{step.name}: {tool} has no budget in BUDGETS"


def test_a_budget_replaces_a_value_or_adds_a_flag_and_never_changes_the_shape():
    train = printed(BY_NAME["train"])
    assert realise(BY_NAME["train"]) == [w if w != "100000" else "20" for w in train]
    export = realise(BY_NAME["train_export"])
    assert export[-3:] == ["--keep-checkpoints", "10", "20"] and "runs/x_export" in export
    assert realise(BY_NAME["trainer"])[:4] == ["trainer", "--ros-args", "--params-file", "config/trainer.yaml"]
    assert set_parameter(["x", "--ros-args", "-p", "a:=1"], "a", "2") == ["x", "--ros-args", "-p", "a:=2"]
    assert set_flag(["x", "--out", "o"], "--h", ["2"]) == ["x", "--out", "o", "--h", "2"]


@pytest.mark.timeout(1200)  # about 4 CPU-minutes; a busy machine stretches it
def test_the_readme_commands_run_as_printed_at_toy_budgets(tmp_path):
    (tmp_path / "bags").mkdir()
    for bag in ("lift_mg_a", "lift_mg_b"):
        (tmp_path / "bags" / bag).symlink_to(REPO / "bags" / bag)
    (tmp_path / "config").symlink_to(REPO / "config")
    t0 = time.monotonic()
    try:
        results = run_steps(STEPS, tmp_path)
    finally:
        with LIVE_LOCK:
            for proc in LIVE:
                proc.kill()
    print(f"\nREADME commands ({time.monotonic() - t0:.0f} s, {LANES} at a time):")
    for step in STEPS:
        ran, failure, seconds = results[step.name]
        print(f"  {'FAIL' if failure else 'ok  '} {seconds:6.1f} s  {step.name}: {ran}")
    failures = [results[s.name][1] for s in STEPS if results[s.name][1]]
    assert not failures, "README commands that fail as printed:\n\n" + "\n\n".join(failures)


# --- the docs' commands: real tools, real flags -----------------------------------------------------

NODE_PARAMETERS = {  # the parameters a node (or a --ros-args tool) declares: its config dataclasses
    "sim_arm": ("fdq_ros.nodes.sim_arm:SimArmConfig",),
    "behavior": ("fdq_ros.nodes.behavior:BehaviorConfig",),
    "recorder": ("fdq_ros.nodes.recorder:RecorderConfig",),
    "policy": ("fdq_ros.nodes.policy:PolicyNodeConfig",),
    "trainer": ("fdq_ros.nodes.trainer:TrainerNodeConfig", "fdq_core.training:TrainConfig"),
    "evaluate": ("fdq_ros.tools.evaluate:EvalConfig",),
    "bag_to_dataset": ("fdq_ros.convert.converter:ConvertConfig",),
}
NODES = ("sim_arm", "behavior", "recorder", "policy", "trainer", "bringup")  # no --help: they start a node


def written_commands() -> list[tuple[str, list[str]]]:
    """(where, words) for each command written in docs/*.md and the README: code-block lines and
    inline spans that start with a console script, `ros2 run fdq_ros` or `python -m`."""
    out = []
    for path in [README, *sorted((REPO / "docs").glob("*.md"))]:
        text = path.read_text()
        for block in re.findall(r"```[^\n]*\n(.*?)```", text, re.S):
            for line in block.replace("\\\n", " ").splitlines():
                out.append((path.name, line.strip()))
        out += [(path.name, s) for s in re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))]
    commands = []
    for where, line in out:
        line = re.sub(r"^(\$ )?(\w+=\S+ )*", "", line)  # a prompt, environment assignments
        try:
            words = shlex.split(line, comments=True)
        except ValueError:
            continue
        if words[:3] == ["ros2", "run", "fdq_ros"]:
            words = words[3:]
        elif not (words[:2] == ["python", "-m"] and len(words) > 2 or words and words[0] in console_scripts()):
            continue
        words = [w.strip("[]") for w in words if w not in ("|", "...")]  # optional parts are checked too
        if words:
            commands.append((where, words))
    return commands


@functools.cache
def help_text(tool: str, sub: str | None) -> str:
    """`tool [sub] --help`, in this process (the tools' imports once, not one interpreter per tool)."""
    module, func = console_scripts()[tool].split(":")
    main = getattr(importlib.import_module(module), func)
    buf, argv = io.StringIO(), sys.argv
    sys.argv = [tool, *([sub] if sub else []), "--help"]
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
            main()
    except SystemExit:
        pass
    finally:
        sys.argv = argv
    return buf.getvalue()


def node_parameters(node: str) -> set[str]:
    from fdq_core.cli import VARIANTS

    names = set(VARIANTS) if node == "trainer" else set()
    for target in NODE_PARAMETERS[node]:
        module, cls = target.split(":")
        names |= {f.name for f in dataclasses.fields(getattr(importlib.import_module(module), cls))}
    return names


def problems_of(words: list[str]) -> list[str]:
    """What is wrong with a written command: a tool that is not a console script (or a module that
    does not exist), a --flag its --help does not list, a -p name its node does not declare."""
    scripts = console_scripts()
    problems = []
    if words[0] == "python":
        module = words[2]
        if "<" not in module and not any((REPO / (module.replace(".", "/") + ext)).exists()
                                         for ext in (".py", "/__init__.py")):
            problems.append(f"no module {module}")
        by_module = {t.split(":")[0]: n for n, t in scripts.items()}
        if module not in by_module:
            return problems
        words = [by_module[module], *words[3:]]
    tool = words[0]
    if "<" in tool:  # `ros2 run fdq_ros <executable>`
        return problems
    if tool not in scripts:
        return [*problems, f"{tool} is not a console script of setup.py"]
    end = words.index("--ros-args") if "--ros-args" in words else len(words)
    flags = [w.split("=")[0] for w in words[1:end] if w.startswith("--")]
    if tool not in NODES and flags:
        subs: list[str | None] = [None]
        if tool in SUBCOMMAND_TOOLS:
            subs = [words[1]] if len(words) > 1 and not words[1].startswith("-") else ["run", "report"]
        text = "".join(help_text(tool, sub) for sub in subs)
        assert text, f"{tool} --help printed nothing"
        unknown = [f for f in flags if not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", text)]
        if unknown:
            problems.append(f"`{' '.join([tool, *(s for s in subs if s)])} --help` has no {unknown}")
    for i in range(end, len(words) - 1):
        if words[i] != "-p":
            continue
        node, _, name = words[i + 1].split(":=")[0].rpartition(":")
        node = node if tool == "bringup" else tool
        if node not in NODE_PARAMETERS:
            problems.append(f"-p {name} for {node}, whose parameters this test does not know")
        elif name not in node_parameters(node):
            problems.append(f"{node} has no parameter {name}")
    return problems


def test_the_commands_in_the_docs_name_real_tools_flags_and_parameters():
    commands = written_commands()
    assert len(commands) > 30, f"only {len(commands)} commands found in the docs: the pattern no longer matches"
    problems = [f"{where}: `{shlex.join(words)}`: {problem}" for where, words in commands
                for problem in problems_of(words)]
    assert not problems, "commands in the docs that name no tool, flag or parameter:\n" + "\n".join(problems)


def test_a_wrong_tool_flag_or_parameter_in_the_docs_is_found():
    assert problems_of(["fdq-train", "--steps", "5", "--no-such-flag"]) == ["`fdq-train --help` has no ['--no-such-flag']"]
    assert problems_of(["fdq-study", "report", "--steps", "5"]) == ["`fdq-study report --help` has no ['--steps']"]
    assert problems_of(["fdq-trian"]) == ["fdq-trian is not a console script of setup.py"]
    assert problems_of(["python", "-m", "fdq_ros.nodes.nope"]) == ["no module fdq_ros.nodes.nope"]
    assert problems_of(["policy", "--ros-args", "-p", "polcy:=x.pt2"]) == ["policy has no parameter polcy"]
    assert problems_of(["bringup", "sim_arm", "--ros-args", "-p", "sim_arm:max_episodes:=1"]) == []
    assert problems_of(["evaluate", "--ros-args", "-p", "episodes:=2"]) == []
