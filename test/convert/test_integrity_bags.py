"""Integrity of bags and datasets end to end: the recorder's MCAP carries CRCs, and a bag damaged at
many places (200 random bytes, truncation) either converts to exactly the clean dataset or the
damage is named (error, or the --salvage report), never exit 0 with other data unreported. Plus
values beyond float32's range, SIGTERM, stale temp files and the report path of fdq-convert."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest

from fdq_ros.convert.converter import BagConversionError, convert_bags, main
from fdq_ros.nodes.runtime import child_env
from helpers import blocking_bag, wait_for_reader

pytest.importorskip("rclpy")  # the recorder's module is a ROS node module

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "episode_ids", "stamps_ns")
DAMAGE_BYTES = 200


def _record(path: Path, records: list[bb.Record], chunk_size: int = 2048) -> Path:
    """A bag written the way the recorder writes it (its BagWriter), from the builder's records."""
    from fdq_ros.nodes.recorder import BagWriter

    writer = BagWriter(path, chunk_size=chunk_size)
    for topic, msgtype in bb.TYPES.items():
        writer.add_topic(topic, msgtype)
    for rec in records:
        writer.write(rec.topic, rec.log, bytes(bb.TS.serialize_cdr(rec.msg, bb.TYPES[rec.topic])))
    writer.close()
    return path


def _read(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in KEYS}


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return all(a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in KEYS)


def _recording() -> list[bb.Record]:
    return bb.recording([bb.Episode(states=12, commands=11, success_at=11 if e % 2 else None) for e in range(6)])


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> tuple[Path, Path, dict[str, np.ndarray]]:
    """(spec, clean bag, its dataset)."""
    root = tmp_path_factory.mktemp("clean")
    spec = bb.write_spec(root)
    bag = _record(root / "bag", _recording())
    out = root / "clean.hdf5"
    convert_bags([bag], spec, out)
    return spec, bag, _read(out)


def test_recorded_bag_carries_every_crc_and_converts_like_a_rosbags_bag(clean, tmp_path: Path) -> None:
    from mcap.records import Chunk, DataEnd, Footer
    from mcap.stream_reader import StreamReader

    spec, bag, data = clean
    chunks, data_crc, summary_crc = [], 0, 0
    with next(bag.glob("*.mcap")).open("rb") as stream:
        for record in StreamReader(stream, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Chunk):
                chunks.append(record.uncompressed_crc)
            elif isinstance(record, DataEnd):
                data_crc = record.data_section_crc
            elif isinstance(record, Footer):
                summary_crc = record.summary_crc
    assert len(chunks) > 4 and all(chunks) and data_crc and summary_crc
    reference = bb.write_rosbags(tmp_path / "rosbags_bag", _recording())  # rosbags' own MCAP, no CRCs
    convert_bags([reference], spec, tmp_path / "ref.hdf5")
    assert _same(_read(tmp_path / "ref.hdf5"), data)


def test_a_bag_without_crcs_is_reported_and_a_rewrite_adds_them_with_the_same_data(clean, tmp_path: Path) -> None:
    """rosbags' own MCAP storage leaves every CRC at 0: the report says that damage there cannot be
    detected (the recorder's bags: no such line); scripts/bag_add_crcs.py rewrites such a bag with
    every CRC, and it converts to the same columns without the warning."""
    import importlib.util

    from fdq_ros.convert.reader import mcap_carries_crcs

    spec, bag, data = clean
    plain = bb.write_rosbags(tmp_path / "plain", _recording())
    (plain_mcap,) = plain.glob("*.mcap")
    assert not mcap_carries_crcs(plain_mcap) and mcap_carries_crcs(next(bag.glob("*.mcap")))
    report = convert_bags([plain], spec, tmp_path / "plain.hdf5")
    assert report.bags[0].unchecked == [plain_mcap.name]
    assert f"no CRCs in {plain_mcap.name}: damage inside it cannot be detected" in report.format()
    assert convert_bags([bag], spec, tmp_path / "recorded.hdf5").bags[0].unchecked == []
    assert "no CRCs" not in convert_bags([bag], spec, tmp_path / "recorded2.hdf5").format()

    script = Path(__file__).resolve().parents[2] / "scripts" / "bag_add_crcs.py"
    module_spec = importlib.util.spec_from_file_location("bag_add_crcs", script)
    assert module_spec is not None and module_spec.loader is not None
    tool = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(tool)
    assert tool.main([str(plain), str(tmp_path / "fixed")]) == 0
    fixed = tmp_path / "fixed"
    assert mcap_carries_crcs(fixed / plain_mcap.name)
    assert sorted(p.name for p in fixed.iterdir()) == sorted(p.name for p in plain.iterdir())
    report = convert_bags([fixed], spec, tmp_path / "fixed.hdf5")
    assert report.bags[0].unchecked == [] and _same(_read(tmp_path / "fixed.hdf5"), data)
    assert tool.main([str(plain), str(fixed)]) == 2  # never over an existing bag


def _cases(size: int) -> list[tuple[str, int]]:
    rng = np.random.default_rng(17)
    offsets = sorted({int(x) for x in rng.integers(0, size - DAMAGE_BYTES, 16)})
    # and the places a uniform draw rarely hits: the header, the summary, the footer
    offsets += [0, 8, size - 1200, size - 600, size - DAMAGE_BYTES]
    lengths = [int(size * f) for f in (0.02, 0.2, 0.4, 0.6, 0.8, 0.97)] + [size - 100, size - 37, size - 1]
    return [("corrupt", o) for o in offsets] + [("truncate", n) for n in lengths]


def _convert_cli(bag: Path, spec: Path, out: Path, salvage: bool, capsys) -> tuple[int, str, dict | None]:
    report = out.with_suffix(".json")
    args = [str(bag), "--spec", str(spec), "--out", str(out), "--no-progress", "--report-json", str(report)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no "overflow encountered in cast"
        rc = main(args + (["--salvage"] if salvage else []))
    err = capsys.readouterr().err.strip()
    return rc, err, json.loads(report.read_text()) if rc == 0 else None


def _damage_reported(report: dict) -> bool:
    (bag,) = report["bags"]
    salvage = bag["salvage"] or {}
    return bool(bag["warnings"] or salvage.get("chunks_skipped") or salvage.get("stopped_because", "end of file") != "end of file")


def test_damaged_bag_converts_exactly_or_names_the_damage(clean, tmp_path: Path, capsys) -> None:
    spec, bag, data = clean
    original = next(bag.glob("*.mcap")).read_bytes()
    outcomes = {}
    for kind, where in _cases(len(original)):
        case = tmp_path / f"{kind}_{where}"
        shutil.copytree(bag, case / "bag")
        damaged = bytearray(original)
        if kind == "corrupt":
            noise = np.random.default_rng(where).integers(0, 256, DAMAGE_BYTES, dtype=np.uint8).tobytes()
            damaged[where : where + DAMAGE_BYTES] = noise
        else:
            del damaged[where:]
        (case / "bag" / "bag.mcap").write_bytes(bytes(damaged))
        for salvage in (False, True):
            out = case / f"{'salvage' if salvage else 'plain'}.hdf5"
            rc, err, report = _convert_cli(case / "bag", spec, out, salvage, capsys)
            label = f"{kind} at {where}{' --salvage' if salvage else ''}"
            if rc == 0:
                same = _same(_read(out), data)
                assert same or (salvage and _damage_reported(report)), f"{label}: exit 0 with other data, unreported"
                outcomes[label] = "identical" if same else "salvaged, damage reported"
            else:
                assert rc == 2 and "\n" not in err and "Traceback" not in err, f"{label}: {err}"
                assert str(case / "bag") in err, f"{label}: the error does not name the bag: {err}"
                assert not out.exists(), label
                outcomes[label] = "error"
            assert not [p.name for p in case.iterdir() if p.name.startswith(".")], f"{label}: temp files left"
        shutil.rmtree(case)
    # Every CRC covers its bytes: without --salvage no damaged byte goes unnoticed.
    assert all(v == "error" for k, v in outcomes.items() if "--salvage" not in k), outcomes
    # --salvage recovers the chunks that pass their CRC (the summary's schemas stand in for a
    # damaged first chunk), and a salvage that changed the data always says so.
    salvaged = [v for k, v in outcomes.items() if k.startswith("corrupt") and "--salvage" in k]
    assert salvaged.count("salvaged, damage reported") >= 8, outcomes


def test_a_chunk_crc_mismatch_is_named_and_skipped_with_salvage(clean, tmp_path: Path) -> None:
    """Damage inside one chunk's compressed bytes, the data-section CRC put right: only the chunk's
    own CRC (or zstd) can tell, and it is the one named."""
    import zlib

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    spec, bag, _data = clean
    shutil.copytree(bag, tmp_path / "bag")
    file = tmp_path / "bag" / "bag.mcap"
    raw = bytearray(file.read_bytes())
    with file.open("rb") as stream:
        reader = StreamReader(stream, emit_chunks=True)
        starts = []
        for record in reader.records:
            if isinstance(record, Chunk):
                starts.append(stream.tell() - len(record.data))
    start = starts[2]
    raw[start + 20] ^= 0x01  # one bit of the third chunk's compressed data
    data_end = raw.rindex(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00")
    raw[data_end + 9 : data_end + 13] = zlib.crc32(bytes(raw[:data_end])).to_bytes(4, "little")
    file.write_bytes(bytes(raw))
    with pytest.raises(BagConversionError, match=r"bag.*(CRC|damaged).*--salvage"):
        convert_bags([tmp_path / "bag"], spec, tmp_path / "out.hdf5")
    report = convert_bags([tmp_path / "bag"], spec, tmp_path / "out.hdf5", salvage=True)
    assert report.bags[0].salvage["chunks_skipped"] == 1
    assert any("CRC" in w or "decompress" in w for w in report.bags[0].warnings)


# -- values as stored ----------------------------------------------------------------------------


def _with_value(records: list[bb.Record], topic: str, index: int, change) -> list[bb.Record]:
    """The records with the `index`-th message of `topic` changed in place by `change(msg)`."""
    mine = [r for r in records if r.topic == topic]
    change(mine[index].msg)
    return records


def _set_x(value: float):
    def change(msg) -> None:
        msg.pose.position.x = value
    return change


def _set_reward(value: float):
    def change(msg) -> None:
        msg.position[0] = value
    return change


@pytest.mark.parametrize(("topic", "index", "setter", "dropped"), [
    ("/eef", 2, _set_x, 2),  # inside an episode: the step and the one before it go
    ("/eef", 4, _set_x, 0),  # the success state: the terminal transition is kept (next = its obs)
    ("/eef", 9, _set_x, 1),  # the last state of episode 1: the episode ends on the transition before
    ("/task_state", 3, _set_reward, 1),
])
def test_beyond_float32_is_dropped_exactly_like_nan(tmp_path: Path, topic: str, index: int, setter,
                                                    dropped: int) -> None:
    """1e39 is finite in float64 (the aligner's check) but inf in the float32 file: it must be
    treated as NaN is, with the same dataset and the same report."""
    spec = bb.write_spec(tmp_path)
    episodes = [bb.Episode(states=5, commands=4, success_at=4), bb.Episode(states=5, commands=4)]
    results = {}
    for name, value in (("nan", float("nan")), ("huge", 1e39)):
        bag = _record(tmp_path / f"bag_{name}", _with_value(bb.recording(episodes), topic, index, setter(value)))
        out = tmp_path / f"{name}.hdf5"
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            report = convert_bags([bag], spec, out).to_dict()
        for key in ("output", "bags", "seconds"):
            report.pop(key)
        results[name] = (report, _read(out))
    assert results["huge"][0] == results["nan"][0]
    assert results["nan"][0]["dropped_total"] == dropped
    assert _same(results["huge"][1], results["nan"][1])
    assert all(np.isfinite(results["huge"][1][k]).all() for k in ("observations", "next_observations", "rewards"))


def test_dataset_writer_refuses_values_that_are_not_finite_as_stored(tmp_path: Path) -> None:
    from fdq_core.data.dataset import DatasetError
    from fdq_core.data.hdf5 import DatasetWriter

    with DatasetWriter(tmp_path / "d.hdf5", 1, 1) as writer:
        row = {"observations": [[1e39]], "actions": [[0.0]], "rewards": [0.0], "next_observations": [[0.0]],
               "terminals": [False], "timeouts": [False]}
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            with pytest.raises(DatasetError, match=r"'observations' would store 1 NaN/inf values as float32"):
                writer.append(row)
    assert not list(tmp_path.iterdir())


# -- fdq-convert: signals, leftovers, the report path --------------------------------------------


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_mid_conversion_leaves_nothing(clean, tmp_path: Path, signum: int) -> None:
    spec, bag, _data = clean
    blocking = blocking_bag(tmp_path)
    out = tmp_path / "out" / "data.hdf5"
    out.parent.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "fdq_ros.convert.converter", str(bag), str(blocking), "--spec", str(spec),
         "--out", str(out), "--no-progress", "--report-json", str(tmp_path / "out" / "report.json")],
        env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # Python turns SIGINT into KeyboardInterrupt only if it is not ignored at start (a background job)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    writer_fd = None
    try:
        writer_fd = wait_for_reader(proc, blocking / "blocking.mcap", "the converter")
        assert [p.name for p in out.parent.iterdir() if p.name.endswith(".partial")], "no temp file yet"
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if writer_fd is not None:
            os.close(writer_fd)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == (143 if signum == signal.SIGTERM else 130), stderr
    assert stderr.strip() == f"fdq-convert: interrupted ({signal.Signals(signum).name}); nothing was written"
    assert list(out.parent.iterdir()) == []


# Runs fdq-convert's main N times in one process, each with SIGTERM raised at a random moment of it
# (a SIGALRM timer): one JSON line per run, whether the signal came while its handler was installed, the exit status, what stderr said.
_SWEEP = """
import contextlib, io, json, os, random, signal, sys, time
from pathlib import Path
from fdq_ros.convert.converter import main
bag, spec, out, n, seed = sys.argv[1], sys.argv[2], Path(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
rng = random.Random(seed)
fired = []
signal.signal(signal.SIGALRM, lambda *_: (fired.append("alarm"), signal.raise_signal(signal.SIGTERM)))
signal.signal(signal.SIGTERM, lambda *_: fired.append("outside"))  # outside fdq-convert's block: it missed

def convert(target, delay):
    fired.clear()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        signal.setitimer(signal.ITIMER_REAL, delay)
        code = main([bag, "--spec", spec, "--out", str(target), "--no-progress"])
        signal.setitimer(signal.ITIMER_REAL, 0)
    return {"fired": fired == ["alarm"], "code": code, "out": target.exists(), "stderr": err.getvalue()}

print(json.dumps(convert(out / "warm.hdf5", 0)))  # no signal (a delay of 0 disarms the timer)
start = time.perf_counter()
print(json.dumps(convert(out / "timed.hdf5", 0)))
span = 1.5 * (time.perf_counter() - start)  # signals over the whole of a run and a little after
for i in range(n):
    print(json.dumps(convert(out / f"{i}.hdf5", rng.uniform(1e-6, span))))
# What is tested is main's status per run. The process itself may end by SIGINT: CPython marks an interrupt
# raised inside string-exec'd code (generated message classes) as unhandled even once it was caught.
sys.stdout.flush()
os._exit(0)
"""


def test_randomly_timed_sigterm_never_ends_in_a_published_dataset_and_exit_0(clean, tmp_path: Path) -> None:
    """The property behind the shutdown rule: whenever SIGTERM comes during a conversion, the tool
    exits 143 with its one line and publishes nothing, wherever in the work the handler ran (a
    callback that drops the interrupt included); a run the signal missed converts as usual."""
    spec, bag, data = clean
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.run([sys.executable, "-c", _SWEEP, str(bag), str(spec), str(out), "24", "7"],
                          env=child_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    runs = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(runs) == 26
    for run in runs:
        if run["fired"]:
            last = run["stderr"].strip().splitlines()[-1]
            assert run["code"] == 143, run
            if run["out"]:  # the signal came after the dataset was published: said so, and it is complete
                assert last.startswith("fdq-convert: interrupted (SIGTERM); ") and "was written" in last, run
            else:
                assert last == "fdq-convert: interrupted (SIGTERM); nothing was written", run
        else:
            assert run["code"] == 0 and run["out"], run
    assert sum(r["fired"] for r in runs) >= 1, "no signal came during a conversion: the sweep tested nothing"
    for path in out.glob("*.hdf5"):
        assert _same(_read(path), data)
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "temp files left behind"


def test_stale_temp_files_of_the_target_are_removed(clean, tmp_path: Path) -> None:
    spec, bag, _data = clean
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead_pid = int(dead.stdout)
    stale = [tmp_path / ".data.hdf5.abc_1234.partial", tmp_path / f".data.hdf5.{dead_pid}.x1y2z3w4.partial"]
    live = tmp_path / f".data.hdf5.{os.getpid()}.k9k9k9k9.partial"  # a writer still running
    other = tmp_path / ".data.hdf5.old.abc_1234.partial"  # some other target's
    for path in [*stale, live, other]:
        path.write_bytes(b"half")
    convert_bags([bag], spec, tmp_path / "data.hdf5")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["data.hdf5", live.name, other.name])


def test_report_json_path_is_checked_before_any_work(clean, tmp_path: Path, capsys) -> None:
    spec, bag, _data = clean
    (tmp_path / "file").write_text("not a folder")
    out = tmp_path / "data.hdf5"
    rc = main([str(bag), "--spec", str(spec), "--out", str(out), "--no-progress",
               "--report-json", str(tmp_path / "file" / "report.json")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "report" in err and str(tmp_path / "file") in err, err
    assert not out.exists()
    rc = main([str(bag), "--spec", str(spec), "--out", str(out), "--no-progress", "--report-json", str(tmp_path)])
    assert rc == 2 and "directory" in capsys.readouterr().err and not out.exists()
    assert main([str(bag), "--spec", str(spec), "--out", str(out), "--no-progress",
                 "--report-json", str(tmp_path / "report.json")]) == 0
    assert json.loads((tmp_path / "report.json").read_text())["kept"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.hdf5", "file", "report.json"]


def test_inspect_refuses_a_damaged_bag_exactly_where_the_converter_does(clean, tmp_path: Path, capsys) -> None:
    """A bag without CRCs, damaged inside: fdq-inspect exits 2 wherever fdq-convert does (it had drafted
    a spec from the part it could read, 4 of 72 messages, with exit 0), and --salvage inspects it."""
    from fdq_ros.convert.inspect.cli import main as inspect_main

    spec, _bag, _data = clean
    plain = bb.write_rosbags(tmp_path / "plain", _recording())
    (mcap,) = plain.glob("*.mcap")
    original = mcap.read_bytes()
    missing = 0
    for where in sorted(int(x) for x in np.random.default_rng(3).integers(0, len(original) - DAMAGE_BYTES, 12)):
        case = tmp_path / f"damaged_{where}"
        shutil.copytree(plain, case)
        damaged = bytearray(original)
        damaged[where : where + DAMAGE_BYTES] = np.random.default_rng(where).integers(
            0, 256, DAMAGE_BYTES, dtype=np.uint8).tobytes()
        (case / mcap.name).write_bytes(bytes(damaged))
        inspected = inspect_main([str(case)])
        err = capsys.readouterr().err.strip()
        converted, convert_err, _report = _convert_cli(case, spec, tmp_path / f"{where}.hdf5", False, capsys)
        assert inspected == converted, f"damage at {where}: inspect {inspected} ({err}), convert {converted} ({convert_err})"
        if "messages are missing" in err:
            missing += 1
            assert "\n" not in err and str(case) in err and "--salvage" in err, err
            assert inspect_main([str(case), "--salvage"]) == 0
            assert "messages in the bag's index" in capsys.readouterr().out
    assert missing >= 2  # the cases that exited 0 before
