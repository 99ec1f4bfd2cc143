"""Convert rosbag2 / MCAP bags into an fdq HDF5 dataset, by a task spec.

    fdq-convert BAG... --spec config/lift.yaml --out data/lift.hdf5 [--strict] [--salvage]
    ros2 run fdq_ros bag_to_dataset BAG... --spec lift --out data/lift.hdf5

Library entry point: `convert_bags(bags, spec, out) -> ConversionReport`. No rclpy needed: rosbags
decodes from the definitions stored in the bag, and the spec's field paths read rosbags' objects.
The pipeline streams (bag reader -> aligner -> labeler -> block writer), so memory stays flat as
bags grow. Timing contract it relies on: docs/task_spec.md ("Timing contract").
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fdq_core.atomic import publish, temp_beside
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.data.hdf5 import DatasetWriteError, DatasetWriter
from fdq_core.errors import FdqError, run_tool
from fdq_core.progress import progress_bar
from fdq_core.shutdown import interrupt_on_signals, signals_deferred
from fdq_ros.convert.align import StepAligner
from fdq_ros.convert.label import TransitionLabeler
from fdq_ros.convert.plan import TopicPlan, align_config
from fdq_ros.convert.reader import BagReader, BagReadError
from fdq_ros.convert.report import BagReport, ConversionReport
from fdq_ros.convert.sources import BagInput, BagInputError, resolve_bags, sha256_files
from fdq_ros.convert.stamps import StampCheck
from fdq_ros.convert.writer import TransitionWriter
from fdq_ros.spec.task_spec import (
    TF_STATIC_TOPIC,
    TaskSpec,
    TaskSpecError,
    load_task_spec,
    with_reward_signal,
)

CONVERTER_VERSION = "1.0.0"
PROGRESS_EVERY = 64  # steps
TRIM_EVERY = 4096  # messages: bounds the aligner's buffers through stretches without commands


class BagConversionError(FdqError):
    """The conversion cannot produce a trustworthy dataset; the message says what and what to do.

    The bag -> dataset conversion failing as a whole (nothing is written). Not
    `fdq_ros.spec.codec.MessageFieldError`, which is one message lacking a field the spec names (the
    converter counts those and goes on)."""


class StrictModeError(BagConversionError):
    """--strict was given and some steps would have been dropped."""


# -- checks before reading -----------------------------------------------------------------------


def _check_topics(bag: BagInput, reader: BagReader, plan: TopicPlan, several: bool) -> None:
    """The bag has every topic of the plan, in the spec's types; of several bags, some may lack a
    success-only topic (`_check_success_seen`)."""
    present = reader.topics
    optional = plan.optional | ({plan.success_topic} if several and plan.success_topic else set())
    missing = [t for t in plan.topics if t not in present and t not in optional]
    if missing:
        listing = ", ".join(f"{t} ({present[t]})" for t in sorted(present)) or "none"
        raise BagConversionError(
            f"{bag.label}: the task spec needs topic(s) {missing} but the bag has none of them. "
            f"Topics in the bag: {listing}. Record them, or use the spec the bag was recorded with."
        )
    wrong = [
        f"{t} is {present[t]} in the bag, the spec expects {p.msgtype}"
        for t, p in plan.topics.items()
        if t in present and present[t] != p.msgtype
    ]
    if wrong:
        raise BagConversionError(f"{bag.label}: wrong message type: {'; '.join(wrong)}. Fix the spec or the recorder.")


def _check_success_seen(task: TaskSpec, report: ConversionReport) -> None:
    """A success topic may be missing from some bags (each is then an episode without success, said in
    its warnings), but not from all: that is a wrong topic name, not a run of failures."""
    topic = task.success.topic
    lacking = [b for b in report.bags if topic not in b.topics]
    if lacking and len(lacking) == len(report.bags):
        raise BagConversionError(
            f"no bag has the success topic {topic} ({task.success.type}) of task spec {task.source}: "
            "fix success.topic, or record it")
    for b in lacking:
        b.warnings.append(f"no {topic} in this bag: its episode has no success")


def _check_one_clock(bag: BagInput, task: TaskSpec, plan: TopicPlan, checks: dict[str, StampCheck]) -> None:
    """Header stamps on another clock than the receive times (sim time against the logger's wall clock)
    cannot be paired with topics placed by receive time: a success logged on the wall clock would land
    on another episode's steps. Raised once the stamps' clock is known (fdq_ros/convert/stamps.py)."""
    other = sorted(t for t, c in checks.items() if c.other_clock and t in plan.topics)
    by_log = sorted(t for t in plan.topics if t != TF_STATIC_TOPIC and task.timing(t).stamp == "log")
    if other and by_log:
        lag = checks[other[0]].figures()["typical_latency_s"]
        raise BagConversionError(
            f"{bag.label}: the header stamps of {', '.join(other)} are on another clock than the receive times "
            f"(receive time - stamp {lag:+.1f} s: sim time, or an unsynchronised machine), but "
            f"{', '.join(by_log)} {'is' if len(by_log) == 1 else 'are'} placed by receive time, so the two cannot "
            "be paired -> set alignment.stamp: log (every topic by its receive time), or record "
            f"{', '.join(by_log)} stamped on the stamps' clock")


# -- the conversion ------------------------------------------------------------------------------


def convert_bags(
    bags: Sequence[str | Path],
    spec: TaskSpec | str | Path,
    out: str | Path,
    *,
    strict: bool = False,
    salvage: bool = False,
    progress: bool = False,
    settle_s: float = 2.0,
) -> ConversionReport:
    """Convert bags to one HDF5 dataset at `out`; raises BagConversionError (nothing written) on failure."""
    started = time.perf_counter()
    try:
        task = spec if isinstance(spec, TaskSpec) else load_task_spec(spec)
        inputs = resolve_bags(bags)
    except (TaskSpecError, BagInputError) as err:
        raise BagConversionError(str(err)) from None
    report = ConversionReport(output=str(out), task=task.name)
    labeler = TransitionLabeler(
        horizon=task.horizon,
        success_ends_episode=task.success_ends_episode,
        reward_from_success=task.reward.source == "success",
        low=task.command.low,
        high=task.command.high,
    )
    try:
        writer = DatasetWriter(out, task.obs_dim, task.act_dim, extra=TransitionWriter.EXTRA)
    except DatasetWriteError as err:
        raise BagConversionError(str(err)) from None
    try:  # from here on every way out either commits or aborts the writer (its temp file)
        rows = TransitionWriter(writer, labeler.stats, task.feature_names)
        checks: dict[str, StampCheck] = {}  # per topic, over all bags (one bag per episode: learnt once)
        for bag in inputs:
            report.bags.append(_convert_one(bag, task, labeler, rows, salvage, progress, settle_s, checks,
                                            len(inputs) > 1))
        report.stamps = {t: c.figures() for t, c in sorted(checks.items())}
        _check_success_seen(task, report)
        rows.flush()  # the last transitions: their finiteness check can still drop some
        report.absorb_labels(labeler.stats)
        if strict and report.dropped_total:
            raise StrictModeError(
                f"--strict: {report.dropped_total} step(s) would be dropped "
                f"({report.dropped_summary()}); fix the recording or drop --strict"
            )
        if rows.total == 0:
            errors = [e for b in report.bags for e in b.first_errors]
            raise BagConversionError(
                f"no transition could be built from {[b.label for b in inputs]} "
                f"(dropped: {report.dropped_summary() or 'none'}; steps: {report.steps})"
                + (f"; unreadable messages: {'; '.join(errors)}" if errors else "")
                + ". Check that the bag holds commands and observations of this task spec."
            )
        report.seconds = time.perf_counter() - started
        writer.commit(_attrs(task, report))
    except BagConversionError:
        writer.abort()
        raise
    except (BagReadError, DatasetWriteError) as err:
        writer.abort()
        raise BagConversionError(str(err)) from None
    except BaseException:
        writer.abort()
        raise
    return report


def _attrs(task: TaskSpec, report: ConversionReport) -> dict[str, Any]:
    return {
        "feature_names": task.feature_names,
        "action_names": task.action_names,
        "control_rate_hz": float(task.control_rate_hz),
        "task_name": task.name,
        "task_spec": task.to_yaml(),
        "task_spec_dict": task.to_dict(),
        "task_fingerprint": task.fingerprint(),
        "source_bags": [{"path": b.path, "sha256": b.sha256} for b in report.bags],
        "converter_version": CONVERTER_VERSION,
        "conversion_report": report.to_dict(),
    }


def _convert_one(  # one bag through reader -> aligner -> labeler -> writer; returns its report
    bag: BagInput,
    task: TaskSpec,
    labeler: TransitionLabeler,
    writer: TransitionWriter,
    salvage: bool,
    progress: bool,
    settle_s: float,
    checks: dict[str, StampCheck],
    several: bool,
) -> BagReport:
    problems: dict[str, Any] = {}
    aligner = StepAligner(align_config(task, settle_s))
    try:
        plan = TopicPlan(task, aligner, problems, checks)
    except TaskSpecError as err:
        raise BagConversionError(str(err)) from None
    lying_before = {t: c.lying for t, c in checks.items()}
    bag_report = BagReport(path=str(bag.path), storage=bag.storage, sha256=sha256_files(bag.files))
    with BagReader(bag, salvage=salvage) as reader:
        if not reader.topics or all(c.expected == 0 for c in reader.counts.values()):
            raise BagConversionError(f"{bag.label}: the bag is empty (no messages); record some data or drop this bag")
        _check_topics(bag, reader, plan, several)
        wanted = [t for t in plan.topics if t in reader.topics]
        # Progress in control steps (one per command in lock-step data), updated as steps resolve.
        total = reader.counts[task.command.topic].expected if task.alignment.step_source == "command" else None
        bar = _progress_bar(progress, total, bag.path.name)
        _stream(reader, wanted, plan, labeler, writer, bar)
        _check_one_clock(bag, task, plan, checks)
        _report_reading(bag, reader, plan, wanted, salvage, bag_report)
    _report_alignment(task, aligner, problems, bag_report)
    bag_report.lying_stamps = {t: c.lying - lying_before.get(t, 0) for t, c in checks.items()
                               if c.lying > lying_before.get(t, 0)}
    return bag_report


def _stream(
    reader: BagReader, wanted: list[str], plan: TopicPlan, labeler: TransitionLabeler, writer: TransitionWriter,
    bar: Any,
) -> None:
    """Every message of the `wanted` topics to its handler, each resolved step labelled and its
    transitions written as they come, then the rest once the bag ends; `bar` (if any) is closed."""
    aligner = plan.aligner
    dispatch = {t: p.handle for t, p in plan.topics.items()}
    events = aligner.events
    feed = labeler.feed
    out = labeler.out
    shown = 0
    try:
        trim_at = TRIM_EVERY
        for topic, log_time, msg in reader.messages(wanted):
            dispatch[topic](log_time, msg)
            trim_at -= 1
            if not trim_at:
                aligner.trim()
                trim_at = TRIM_EVERY
            if events:
                for event in events:
                    feed(event)
                events.clear()
                if out:
                    writer.extend(out)
                    out.clear()
                if bar is not None and aligner.steps - shown >= PROGRESS_EVERY:
                    bar.update(aligner.steps - shown)
                    shown = aligner.steps
        aligner.finish()
        for event in events:
            feed(event)
        events.clear()
        writer.extend(out)
        out.clear()
    finally:
        if bar is not None:
            bar.update(aligner.steps - shown)
            bar.close()


def _report_reading(
    bag: BagInput, reader: BagReader, plan: TopicPlan, wanted: list[str], salvage: bool, bag_report: BagReport,
) -> None:
    """What the bag gave (messages, topics, salvage, integrity) into `bag_report`; raises BagConversionError
    for a bag that gave nothing usable, or lost messages without --salvage."""
    count = sum(reader.counts[t].read for t in wanted)
    bag_report.messages = count
    if plan.tf is not None:
        for k, emitted in enumerate(plan.tf.emitted):
            if not emitted:
                raise BagConversionError(str(plan.tf.missing_error(k, bag.label)))
    if count == 0:
        raise BagConversionError(f"{bag.label}: no messages on the spec's topics {wanted}; nothing to convert")
    bag_report.topics = {
        t: {"type": c.msgtype, "expected": c.expected, "read": c.read, "undecodable": c.undecodable}
        for t, c in sorted(reader.counts.items())
        if t in plan.topics
    }
    integrity = reader.integrity_problems(wanted)
    if reader.salvaged is not None:
        info = reader.salvaged
        bag_report.salvage = {
            "bytes_total": info.bytes_total, "bytes_read": info.bytes_read,
            "chunks_read": info.chunks_read, "chunks_skipped": info.chunks_skipped,
            "stopped_because": info.stopped_because,
        }
        bag_report.warnings.extend(info.damage)
    bag_report.warnings.extend(reader.crc_problems)  # only with --salvage (else they raised)
    bag_report.unchecked = list(reader.unchecked)
    if integrity:
        if not salvage:
            raise BagConversionError(
                f"{bag.label}: the bag is corrupted, messages are missing: {'; '.join(integrity)}. "
                "Rerun with --salvage to convert what is readable."
            )
        bag_report.warnings.extend(integrity)


def _report_alignment(
    task: TaskSpec, aligner: StepAligner, problems: dict[str, Any], bag_report: BagReport,
) -> None:
    """The aligner's figures and the unreadable messages counted by the handlers into `bag_report`."""
    bag_report.out_of_order = aligner.out_of_order_counts()
    bag_report.sync = aligner.sync_figures()
    bag_report.late_commands = aligner.late_commands
    if aligner.fast_steps * 10 > aligner.steps:
        bag_report.warnings.append(
            f"{task.command.topic}: {aligner.fast_steps} of {aligner.steps} commands came less than half a "
            f"control period after the previous one: the stream is faster than control_rate_hz "
            f"({task.control_rate_hz:g} Hz) and each of its commands became a step; set alignment.step_source: "
            "grid and command.aggregate (latest, mean or sum; docs/task_spec.md)")
    bag_report.duplicate_commands = aligner.duplicate_commands
    bag_report.steps = aligner.steps
    bag_report.gaps = aligner.gaps
    bag_report.invalid = {k: v for k, v in problems.items() if not k.startswith("first_error:")}
    bag_report.first_errors = [str(v) for k, v in problems.items() if k.startswith("first_error:")]


def _progress_bar(enabled: bool, total: int | None, name: str) -> Any:
    if not enabled:
        return None
    return progress_bar(total, f"convert {name}", "step")


# -- CLI -----------------------------------------------------------------------------------------


def strip_ros_args(argv: Sequence[str]) -> list[str]:
    """Drop `--ros-args ... [--]` (what `ros2 run` appends) so argparse sees only our options."""
    out: list[str] = []
    inside = False
    for arg in argv:
        if arg == "--ros-args":
            inside = True
            continue
        if inside:
            if arg == "--":
                inside = False
            continue
        out.append(arg)
    return out


@dataclass
class ConvertConfig:
    """One conversion. The fields are fdq-convert's flags (`bags` positional) and the ROS parameters of
    `ros2 run fdq_ros bag_to_dataset` (fdq_ros/tools/bag_to_dataset.py), declared once here."""

    # rosbag2 directories, .mcap/.db3 files, or folders of bags
    bags: list[str] = field(default_factory=list, metadata={"positional": True, "metavar": "BAG"})
    spec: str = ""  # task spec: a YAML path or a task name (lift, can)
    out: str = ""  # output .hdf5 path (written atomically)
    # label rewards with this named signal of the spec (e.g. shaped_reward) instead of its reward
    reward_signal: str = ""
    strict: bool = False  # fail instead of dropping any step
    salvage: bool = False  # convert the readable part of damaged bags
    report_json: str = ""  # also write the report as JSON to this path
    progress: bool = True  # a progress bar
    settle_s: float = 2.0  # log-time seconds to wait for late messages before resolving a step

    def missing(self) -> list[str]:
        """The settings a conversion cannot do without, by flag, that are not given."""
        return [name for name, value in (("BAG", self.bags), ("--spec", self.spec), ("--out", self.out)) if not value]


def build_parser(prog: str = "fdq-convert", epilog: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog, epilog=epilog,
        description="Convert rosbag2 (MCAP/sqlite3) or bare .mcap/.db3 bags into an fdq HDF5 dataset.",
    )
    add_config_arguments(parser, ConvertConfig)
    return parser


def _report_temp(path: str) -> Path:
    """The report's temp file, made before any work so an unwritable --report-json is refused first."""
    try:
        if Path(path).is_dir():
            raise IsADirectoryError("it is a directory")
        return temp_beside(path, suffix=".tmp")
    except OSError as err:
        raise BagConversionError(f"cannot write the report to {path} ({err}); choose another --report-json path") from None


def main(argv: Sequence[str] | None = None, prog: str = "fdq-convert", epilog: str | None = None) -> int:
    """fdq-convert (or another command's flags, under its `prog`). SIGINT and SIGTERM follow the shutdown
    rule (fdq_core.shutdown): the dataset's temp file is removed and nothing is published (exit 130 / 143)."""
    parser = build_parser(prog, epilog)
    config = config_from_args(ConvertConfig, parser.parse_args(strip_ros_args(sys.argv[1:] if argv is None else argv)))
    if config.missing():
        parser.error(f"the following arguments are required: {', '.join(config.missing())}")
    return convert_main(config, prog=prog)


def convert_main(args: ConvertConfig, prog: str = "fdq-convert") -> int:
    """Run one conversion as a tool: the report printed, one line and exit 2 for bad input."""
    report_tmp: Path | None = None
    report: ConversionReport | None = None

    def body() -> int:
        nonlocal report_tmp, report
        with interrupt_on_signals():
            spec = load_task_spec(args.spec)
            if args.reward_signal:
                spec = with_reward_signal(spec, args.reward_signal)
            if args.report_json:  # written atomically at the end
                with signals_deferred():  # made and held in one step: the finally below removes it
                    report_tmp = _report_temp(args.report_json)
            report = convert_bags(
                args.bags, spec, args.out, strict=args.strict, salvage=args.salvage,
                progress=args.progress, settle_s=args.settle_s,
            )
            print(report.format())
            if report_tmp is not None:
                try:
                    report_tmp.write_text(report.to_json())
                    publish(report_tmp, args.report_json)
                except OSError as err:
                    raise BagConversionError(f"{args.out} was written, but not its report {args.report_json} "
                                             f"({err})") from None
        return 0

    def kept() -> str:
        return f"{args.out} was written, its report was not" if report is not None else "nothing was written"

    try:
        return run_tool(prog, body, kept)
    finally:
        if report_tmp is not None:
            report_tmp.unlink(missing_ok=True)


if __name__ == "__main__":
    sys.exit(main())
