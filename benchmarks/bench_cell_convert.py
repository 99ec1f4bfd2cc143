"""Converter throughput on a cell-shaped folder of per-episode bags vs the floor (rosbags' own read +
deserialise of every message of the same bags, in the same process), for both storages.

    python -m benchmarks.bench_cell_convert [--episodes 50] [--rounds 3] [--quick]

The folder is test/cell_bags.py's (issue 37): 100 Hz joint states, the end effector only in /tf, a
15 Hz tracker logged 40 ms late with 5% drops, a TwistStamped arm plus a Float64 gripper, a Bool
success once per successful episode, one bag per episode; converted by its hand-written multi-part
spec (CELL_SPEC_TEXT), every message of every bag read by both passes. Per storage, A (floor: one
AnyReader per bag, as the converter opens them) and B (converter) rounds alternate on the same bags;
medians, rates (messages/s, wall and CPU) and the converter/floor ratio; plus rosbags with all the
bags in one AnyReader (its per-bag setup paid once: what per-episode bags cost the floor). Prints a table and writes benchmarks/results/cell_convert.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "cell_convert.json"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def floor_pass(bags: list[Path]) -> tuple[int, float, float]:
    """rosbags' AnyReader, bag by bag, deserialising every message: the speed limit of any converter.
    Returns (messages, wall s, CPU s)."""
    from rosbags.highlevel import AnyReader

    start, cpu = time.perf_counter(), time.process_time()
    n = 0
    for bag in bags:
        with AnyReader([bag]) as reader:
            deserialize = reader.deserialize
            for conn, _t, raw in reader.messages():
                deserialize(raw, conn.msgtype)
                n += 1
    return n, time.perf_counter() - start, time.process_time() - cpu


def one_reader_pass(bags: list[Path]) -> tuple[int, float, float]:
    """The same, all bags in one AnyReader: the per-bag cost of opening a reader (parsing the bag's
    message definitions, generating deserialisers) paid once. Returns (messages, wall s, CPU s)."""
    from rosbags.highlevel import AnyReader

    start, cpu = time.perf_counter(), time.process_time()
    n = 0
    with AnyReader(list(bags)) as reader:
        deserialize = reader.deserialize
        for conn, _t, raw in reader.messages():
            deserialize(raw, conn.msgtype)
            n += 1
    return n, time.perf_counter() - start, time.process_time() - cpu


def converter_pass(bags: list[Path], spec, out: Path) -> tuple[int, float, float, dict]:
    """The whole conversion (hashing, reading, aligning, pairing the parts, labelling, HDF5)."""
    from fdq_ros.convert.converter import convert_bags

    start, cpu = time.perf_counter(), time.process_time()
    report = convert_bags(bags, spec, out)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return report.messages, wall, cpu, {"kept": report.kept, "dropped": report.dropped,
                                        "episodes": report.episodes, "successes": report.successes}


def bench_storage(storage: str, episodes: int, rounds: int, seed: int, tmp: Path) -> dict:
    import cell_bags as cb

    start = time.perf_counter()
    gt = cb.write_cell_bags(tmp / storage, episodes=episodes, seed=seed, storage=storage)
    written_s = time.perf_counter() - start
    spec = cb.cell_spec()
    times: dict[str, list[float]] = {"floor_wall": [], "floor_cpu": [], "conv_wall": [], "conv_cpu": [],
                                     "one_reader_wall": [], "one_reader_cpu": []}
    msgs, details = 0, {}
    for _ in range(rounds):  # interleaved A B A B ...
        n_floor, wall, cpu = floor_pass(gt.bags)
        times["floor_wall"].append(wall)
        times["floor_cpu"].append(cpu)
        n_conv, wall, cpu, details = converter_pass(gt.bags, spec, tmp / f"{storage}.hdf5")
        times["conv_wall"].append(wall)
        times["conv_cpu"].append(cpu)
        n_one, wall, cpu = one_reader_pass(gt.bags)
        times["one_reader_wall"].append(wall)
        times["one_reader_cpu"].append(cpu)
        if not n_floor == n_conv == n_one:
            raise RuntimeError(f"{storage}: the floor read {n_floor} messages, the converter {n_conv}, one reader {n_one}")
        msgs = n_conv
    med = {k: statistics.median(v) for k, v in times.items()}
    rates = {k: msgs / v for k, v in med.items()}
    paired = statistics.median(f / c for f, c in zip(times["floor_cpu"], times["conv_cpu"], strict=True))
    size = sum(f.stat().st_size for f in (tmp / storage).rglob("*") if f.is_file())
    return {
        "bags": len(gt.bags), "steps": gt.steps, "messages": msgs, "bytes": size, "written_s": written_s,
        "seconds": times, "median_seconds": med, "msgs_per_s_median": rates,
        "ratio_converter_to_floor_wall": rates["conv_wall"] / rates["floor_wall"],
        "ratio_converter_to_floor_cpu": rates["conv_cpu"] / rates["floor_cpu"],
        "ratio_converter_to_floor_cpu_paired_median": paired,
        "ratio_converter_to_one_reader_cpu": rates["conv_cpu"] / rates["one_reader_cpu"],
        "conversion": details,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50, help="episodes (= bags) per storage")
    parser.add_argument("--rounds", type=int, default=3, help="A/B rounds per storage")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storages", default="mcap,sqlite3")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 3 episodes, 1 round")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes, args.rounds = 3, 1
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "test"))  # cell_bags, robot_bags: the test bag writers
    from fdq_core.atomic import atomic_write_text

    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_cell_convert_") as tmp:
        for storage in args.storages.split(","):
            results[storage] = bench_storage(storage, args.episodes, args.rounds, args.seed, Path(tmp))
    result = {
        "benchmark": "cell_convert",
        "settings": {"episodes": args.episodes, "rounds": args.rounds, "seed": args.seed, "quick": args.quick,
                     "device": cpu_model()},
        "storages": results,
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                    "load_average": os.getloadavg()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"cell folder: {args.episodes} episodes per storage, {args.rounds} rounds, on {cpu_model()}")
    print(f"{'':<44}{'wall s':>9}{'msg/s':>10}{'CPU s':>9}{'msg/s':>10}")
    for storage, r in results.items():
        med, rates = r["median_seconds"], r["msgs_per_s_median"]
        for label, key in ((f"{storage}: floor (rosbags read+deserialise)", "floor"),
                           (f"{storage}: converter (bags -> hdf5)", "conv"),
                           (f"{storage}: rosbags, all bags in one reader", "one_reader")):
            print(f"{label:<44}{med[key + '_wall']:>9.3f}{rates[key + '_wall']:>10,.0f}"
                  f"{med[key + '_cpu']:>9.3f}{rates[key + '_cpu']:>10,.0f}")
        print(f"{storage}: {r['messages']} messages, {r['steps']} steps, kept {r['conversion']['kept']}; "
              f"converter/floor: wall {r['ratio_converter_to_floor_wall']:.2f}, CPU "
              f"{r['ratio_converter_to_floor_cpu']:.2f} (paired rounds {r['ratio_converter_to_floor_cpu_paired_median']:.2f})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
