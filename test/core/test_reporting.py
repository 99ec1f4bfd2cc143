"""How results and progress are reported: the Wilson interval, progress lines into a file or pipe
(no carriage-return redraws), and flags derived from a dataclass config."""

from __future__ import annotations

import argparse
import io
from dataclasses import dataclass, field

import pytest

from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.metrics import wilson_interval
from fdq_core.progress import LineProgress, progress_bar


def test_wilson_interval_matches_the_textbook_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    lo, hi = wilson_interval(0, 50)  # not empty at 0 successes, unlike p +- z*sqrt(p(1-p)/n)
    assert lo == 0.0 and hi == pytest.approx(0.0713, abs=1e-3)
    lo, hi = wilson_interval(50, 50)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.9287, abs=1e-3)


def test_progress_into_a_file_is_lines_not_redraws():
    buf = io.StringIO()  # not a terminal
    bar = progress_bar(1000, "train", "step", file=buf, interval_s=0.0)
    assert isinstance(bar, LineProgress)
    for _ in range(5):
        bar.update(200)
    bar.set_postfix(loss="0.1")
    bar.close()
    text = buf.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 6 and lines[-1].startswith("train: 1000/1000 step (100%)") and "loss=0.1" in lines[-1]


def test_progress_lines_are_throttled():
    buf = io.StringIO()
    bar = progress_bar(10_000, "x", file=buf, interval_s=3600.0)
    for _ in range(10_000):
        bar.update()
    assert buf.getvalue() == ""  # nothing until the interval has passed ...
    bar.close()
    assert len(buf.getvalue().splitlines()) == 1  # ... and one line at the end


def test_disabled_progress_writes_nothing():
    buf = io.StringIO()
    bar = progress_bar(10, "x", enabled=False, file=buf)
    bar.update(10)
    bar.close()
    assert buf.getvalue() == ""


@dataclass
class _Config:
    steps: int = field(default=10, metadata={"help": "gradient steps"})
    rate: float = field(default=0.1, metadata={"help": "a share"})
    algo: str = field(default="iql", metadata={"choices": ["iql", "td3_bc"]})
    progress: bool = field(default=True, metadata={"help": "show progress"})
    bags: list[str] = field(default_factory=lambda: ["a"], metadata={"help": "inputs"})
    hidden: int = field(default=3, metadata={"cli": False})


def test_flags_come_from_the_config_fields():
    p = argparse.ArgumentParser()
    add_config_arguments(p, _Config)
    cfg = config_from_args(_Config, p.parse_args(["--steps", "5", "--rate", "0.3", "--no-progress", "--bags", "x", "y"]))
    assert cfg == _Config(steps=5, rate=0.3, algo="iql", progress=False, bags=["x", "y"], hidden=3)
    assert config_from_args(_Config, p.parse_args([])) == _Config()
    with pytest.raises(SystemExit):
        p.parse_args(["--algo", "bcq"])  # not one of the field's choices
    with pytest.raises(SystemExit):
        p.parse_args(["--hidden", "4"])  # cli=False: no flag
