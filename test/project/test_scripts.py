"""The long-running scripts (studies and data that run for hours) keep doing what they were started
with when someone edits them meanwhile: bash reads a script by offset as it goes, so an edit in place
would make a running study execute fragments of the new text. Each body is one `{ ...; exit; }` block,
parsed whole before it runs."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LONG_RUNNING = ("adroit_study.sh", "can_diagnosis.sh", "exorl_data.sh", "exorl_study.sh",
                "locomotion_data.sh", "study_data.sh")


def _stub(path: Path, body: str) -> None:
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


def test_a_study_edited_while_it_runs_finishes_as_started(tmp_path):
    scripts, bin_dir = tmp_path / "scripts", tmp_path / "bin"
    scripts.mkdir()
    bin_dir.mkdir()
    script = scripts / "exorl_study.sh"
    shutil.copy(REPO / "scripts" / "exorl_study.sh", script)
    _stub(scripts / "exorl_data.sh", "exit 0\n")
    calls, release = tmp_path / "calls", tmp_path / "release"
    # fdq-study records its --out and, the first time, waits until the test has edited the script.
    _stub(bin_dir / "fdq-study", f'for a in "$@"; do last="$a"; done; echo "$last" >> {calls}\n'
                                 f'while [ ! -e {release} ]; do sleep 0.05; done\n')
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "GOALS": "top_right bottom_right"}
    proc = subprocess.Popen(["bash", str(script), "maze", str(tmp_path / "data")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not calls.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert calls.exists(), "the first fdq-study call never came"
    with script.open("r+") as f:  # an editor saving in place: same file, every offset shifted
        text = f.read()
        f.seek(0)
        f.write("echo edited >&2; exit 7\n" * 40 + text)
    release.touch()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "edited" not in err
    assert calls.read_text().split() == [f"{tmp_path}/data/maze_{goal}_cql_30000"
                                         for goal in ("top_right", "bottom_right")]


def test_every_long_running_script_is_one_block():
    for name in LONG_RUNNING:
        lines = [line for line in (REPO / "scripts" / name).read_text().splitlines()
                 if line and not line.startswith("#")]
        assert lines[:2] == ["{", "set -euo pipefail"] and lines[-2:] == ["exit", "}"], name
