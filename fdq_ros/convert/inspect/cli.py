"""fdq-inspect's command line: the flags (from InspectConfig), the files it writes, the exit codes.

Kept apart from the library (`inspect_bags`) so that the shutdown rule and the one-line errors of a
tool live in one place: exit 0, or 2 with `fdq-inspect: error: ...` for bad input, and on SIGINT /
SIGTERM the files finished so far and no part of any other (they are written atomically).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.errors import run_tool
from fdq_core.shutdown import interrupt_on_signals
from fdq_ros.convert.inspect.reading import InspectError
from fdq_ros.convert.inspect.statistics import MAX_STAMP_SKEW_S
from fdq_ros.convert.inspect.summary import inspect_bags


@dataclass
class InspectConfig:
    """One look at some bags. The fields are fdq-inspect's flags (`bags` positional); an empty string
    is a flag not given."""

    # rosbag2 directories, .mcap/.db3 files, or folders of bags
    bags: list[str] = field(default_factory=list, metadata={"positional": True, "nargs": "+", "metavar": "bags"})
    spec_out: str = ""  # write a draft task spec (YAML) to this path
    # the draft's command topics, one per part in action order (the first makes the steps; repeat the flag:
    # --command /servo_node/delta_twist_cmds --command /gripper/command); default: guessed
    command: list[str] = field(default_factory=list, metadata={"cli": False})
    name: str = ""  # task name for the draft (default: the first bag's name)
    json: str = ""  # also write the summary as JSON to this path
    salvage: bool = False  # read the readable part of damaged MCAP bags
    # a stamp further than this (s) from the topic's typical latency is a lying stamp
    max_stamp_skew: float = MAX_STAMP_SKEW_S


def build_parser() -> argparse.ArgumentParser:
    """The flags of InspectConfig (`bags` positional)."""
    parser = argparse.ArgumentParser(
        prog="fdq-inspect",
        description="What is in a bag: per topic type, count, rate, stamps, latency, gaps; optionally a "
                    "draft task spec to start from.",
    )
    add_config_arguments(parser, InspectConfig)
    parser.add_argument("--command", action="append", default=[], dest="command", metavar="TOPIC",
                        help="a command topic for the draft, one per part in action order (repeat the flag: "
                             "--command ARM --command GRIPPER; the first makes the steps); default: guessed")
    return parser


def _write(path: str, text: str) -> None:
    from fdq_core.atomic import atomic_path

    try:
        with atomic_path(path) as tmp:
            tmp.write_text(text)
    except OSError as err:
        raise InspectError(f"{path}: cannot write ({err.strerror or err}) -> check the folder exists "
                           "and is writable") from None


def main(argv: Sequence[str] | None = None) -> int:
    """fdq-inspect. SIGINT and SIGTERM follow the shutdown rule (fdq_core.shutdown): the files are
    written atomically, so an interrupted run leaves those it finished and no part of any other."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    written: list[str] = []

    def body() -> int:
        config = config_from_args(InspectConfig, args)
        with interrupt_on_signals():
            summary = inspect_bags(config.bags, command=config.command or None, salvage=config.salvage,
                                   max_stamp_skew_s=config.max_stamp_skew)
            print(summary.format())
            if config.json:
                _write(config.json, summary.to_json() + "\n")
                written.append(config.json)
            if config.spec_out:
                _write(config.spec_out, summary.draft_spec(config.name or Path(config.bags[0]).resolve().stem))
                written.append(config.spec_out)
                print(f"draft task spec: {config.spec_out} (check every GUESS and NOTE before converting)")
        return 0

    return run_tool("fdq-inspect", body, lambda: f"{' and '.join(written)} written" if written else "nothing written")
