"""Converter throughput vs the floor (rosbags' own read + deserialise of the same messages), and
peak memory for a bag and one 4x larger.

    python -m benchmarks.bench_converter [--steps 10000] [--rounds 5]

Writes a synthetic Lift recording (config/lift.yaml topics and types, the sim's timing contract),
then alternates A (floor) and B (converter) rounds on the same bag and reports medians and the
ratio. Memory: each conversion runs in a fresh subprocess that reports its peak RSS (VmHWM, and
ru_maxrss for comparison).
Prints a table and writes benchmarks/results/converter.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from fdq_core.atomic import atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "config" / "lift.yaml"
RESULTS = ROOT / "benchmarks" / "results" / "converter.json"
PERIOD = 50_000_000  # 20 Hz
JOINTS = [f"robot0_joint{i}" for i in range(1, 8)] + ["gripper0_right_finger_joint1", "gripper0_right_finger_joint2"]
AXES = ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
TASK = ["reward", "shaped_reward", "success", "episode", "step", "terminated", "truncated"]


def write_lift_bag(path: Path, steps: int, episode_len: int = 200, seed: int = 0) -> int:
    """A rosbag2/MCAP directory shaped like the recorder's Lift output; returns its message count."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    rng = np.random.default_rng(seed)
    types = {
        "/fdq/joint_states": "sensor_msgs/msg/JointState",
        "/fdq/eef_pose": "geometry_msgs/msg/PoseStamped",
        "/fdq/object_pose": "geometry_msgs/msg/PoseStamped",
        "/fdq/eef_to_object": "geometry_msgs/msg/Vector3Stamped",
        "/fdq/task_state": "sensor_msgs/msg/JointState",
        "/fdq/command": "sensor_msgs/msg/JointState",
        "/clock": "rosgraph_msgs/msg/Clock",
    }

    def header(ns: int):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="world")

    def pose(ns: int, v: np.ndarray):
        return T["geometry_msgs/msg/PoseStamped"](header=header(ns), pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6])))

    def js(ns: int, names: list[str], pos: np.ndarray, vel: bool = False):
        return T["sensor_msgs/msg/JointState"](header=header(ns), name=names, position=pos,
                                                velocity=pos * 0.1 if vel else np.zeros(0), effort=np.zeros(0))

    count = 0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, m, typestore=ts) for t, m in types.items()}

        def put(topic: str, log: int, msg) -> None:
            nonlocal count
            w.write(conns[topic], log, ts.serialize_cdr(msg, types[topic]))
            count += 1

        t = 10**9
        k = 0
        episode = 0
        for _ in range(steps):
            log = t + 100_000
            put("/clock", log, T["rosgraph_msgs/msg/Clock"](clock=header(t).stamp))
            put("/fdq/joint_states", log + 1, js(t, JOINTS, rng.normal(size=9), vel=True))
            put("/fdq/eef_pose", log + 2, pose(t, rng.normal(size=7)))
            put("/fdq/object_pose", log + 3, pose(t, rng.normal(size=7)))
            v = rng.normal(size=3)
            put("/fdq/eef_to_object", log + 4, T["geometry_msgs/msg/Vector3Stamped"](
                header=header(t), vector=T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])))
            last = k == episode_len - 1
            put("/fdq/task_state", log + 5, js(t, TASK, np.array(
                [0.0, 0.1, 0.0, float(episode), float(k), 0.0, float(last)])))
            if not last:
                put("/fdq/command", log + 2_000_000, js(t, AXES, np.clip(rng.normal(size=7), -1, 1)))
                k += 1
                t += PERIOD
            else:
                k = 0
                episode += 1
                t += 2 * PERIOD
    return count


def floor_pass(bag: Path, topics: set[str]) -> tuple[int, float, float]:
    """rosbags read + deserialise of the converter's topics: the speed limit for any converter.

    Returns (messages, wall s, CPU s): on a shared machine CPU time is the steadier measure."""
    start, cpu = time.perf_counter(), time.process_time()
    n = 0
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        deserialize = reader.deserialize
        for conn, _t, raw in reader.messages(connections=conns):
            deserialize(raw, conn.msgtype)
            n += 1
    return n, time.perf_counter() - start, time.process_time() - cpu


def converter_pass(bag: Path, out: Path) -> tuple[int, float, float, dict]:
    """The whole conversion (spec load, hashing, reading, aligning, labelling, HDF5 writing)."""
    from fdq_ros.convert.converter import convert_bags

    start, cpu = time.perf_counter(), time.process_time()
    report = convert_bags([bag], SPEC, out)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return report.messages, wall, cpu, {"kept": report.kept, "dropped": report.dropped, "episodes": report.episodes}


def peak_memory(bag: Path, out: Path) -> dict:
    """Convert in a fresh interpreter and report its peak resident memory.

    Two readings: ru_maxrss (kernel rusage) and VmHWM (the high-water mark of this process image).
    ru_maxrss survives execve, so a child spawned from a big parent starts at the parent's RSS:
    VmHWM is the honest one, ru_maxrss is kept for comparison."""
    code = (
        "import resource, sys, json\n"
        "def hwm():\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM:'):\n"
        "            return int(line.split()[1])\n"
        "from fdq_ros.convert.converter import convert_bags\n"
        "base, base_hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, hwm()\n"
        f"r = convert_bags([{str(bag)!r}], {str(SPEC)!r}, {str(out)!r})\n"
        "peak, peak_hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, hwm()\n"
        "print(json.dumps({'peak_kib': peak_hwm, 'after_imports_kib': base_hwm, 'ru_maxrss_kib': peak,\n"
        "                  'ru_maxrss_after_imports_kib': base, 'messages': r.messages}))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000, help="control steps in the base bag")
    parser.add_argument("--rounds", type=int, default=5, help="A/B rounds")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from fdq_ros.spec.task_spec import load_task_spec

    topics = set(load_task_spec(SPEC).topics()) - {"/clock"}
    with tempfile.TemporaryDirectory(prefix="bench_converter_") as tmp:
        tmpdir = Path(tmp)
        base, big = tmpdir / "base", tmpdir / "big"
        n_base = write_lift_bag(base, args.steps)
        n_big = write_lift_bag(big, 4 * args.steps)
        times: dict[str, list[float]] = {"floor_wall": [], "floor_cpu": [], "conv_wall": [], "conv_cpu": []}
        msgs, details = 0, {}
        for _ in range(args.rounds):  # interleaved A B A B ...
            n_floor, wall, cpu = floor_pass(base, topics)
            times["floor_wall"].append(wall)
            times["floor_cpu"].append(cpu)
            n_conv, wall, cpu, details = converter_pass(base, tmpdir / "out.hdf5")
            times["conv_wall"].append(wall)
            times["conv_cpu"].append(cpu)
            assert n_floor == n_conv, (n_floor, n_conv)
            msgs = n_conv
        med = {k: statistics.median(v) for k, v in times.items()}
        best = {k: min(v) for k, v in times.items()}  # least disturbed round: steadier on a busy host
        # Each A/B pair ran back to back under about the same load: the median of their ratios
        # is the least sensitive to load drifting over the run.
        paired = statistics.median(f / c for f, c in zip(times["floor_cpu"], times["conv_cpu"], strict=True))
        rates = {k: msgs / v for k, v in med.items()}
        mem_base = peak_memory(base, tmpdir / "m1.hdf5")
        mem_big = peak_memory(big, tmpdir / "m4.hdf5")
        sizes = {"base_bytes": sum(p.stat().st_size for p in base.iterdir()),
                 "big_bytes": sum(p.stat().st_size for p in big.iterdir())}
    result = {
        "bag": {"steps": args.steps, "messages_in_bag": n_base, "messages_converted": msgs, **sizes,
                "big_messages_in_bag": n_big},
        "rounds": args.rounds,
        "seconds": times,
        "median_seconds": med,
        "msgs_per_s_median": rates,
        "ratio_converter_to_floor_wall": rates["conv_wall"] / rates["floor_wall"],
        "ratio_converter_to_floor_cpu": rates["conv_cpu"] / rates["floor_cpu"],
        "min_seconds": best,
        "ratio_converter_to_floor_cpu_min": best["floor_cpu"] / best["conv_cpu"],
        "ratio_converter_to_floor_cpu_paired_median": paired,
        "conversion": details,
        "peak_memory_kib": {"base": mem_base, "4x": mem_big},
        "peak_memory_ratio_4x_to_base": mem_big["peak_kib"] / mem_base["peak_kib"],
        "conversion_memory_kib": {  # peak minus the interpreter with the converter imported
            "base": mem_base["peak_kib"] - mem_base["after_imports_kib"],
            "4x": mem_big["peak_kib"] - mem_big["after_imports_kib"],
        },
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                    "load_average": os.getloadavg(),
                    "self_maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss},
    }
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"{'':<34}{'wall s':>9}{'msg/s':>10}{'CPU s':>9}{'msg/s':>10}")
    for label, key in (("floor: rosbags read+deserialise", "floor"), ("converter (bag -> hdf5)", "conv")):
        print(f"{label:<34}{med[key + '_wall']:>9.3f}{rates[key + '_wall']:>10,.0f}"
              f"{med[key + '_cpu']:>9.3f}{rates[key + '_cpu']:>10,.0f}")
    print(f"ratio converter/floor: wall {result['ratio_converter_to_floor_wall']:.2f}, "
          f"CPU {result['ratio_converter_to_floor_cpu']:.2f}  ({msgs} messages, median of {args.rounds} rounds); "
          f"best rounds CPU {result['ratio_converter_to_floor_cpu_min']:.2f}, "
          f"median of paired rounds CPU {paired:.2f}")
    conv_mem = result["conversion_memory_kib"]
    print(f"peak RSS: {mem_base['peak_kib'] / 1024:.1f} MiB ({n_base} msgs) vs "
          f"{mem_big['peak_kib'] / 1024:.1f} MiB ({n_big} msgs, 4x): ratio "
          f"{result['peak_memory_ratio_4x_to_base']:.2f}; above the imports: "
          f"{conv_mem['base'] / 1024:.1f} vs {conv_mem['4x'] / 1024:.1f} MiB")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
