"""Recorder: live topics -> rosbag2 directory (metadata.yaml + .mcap) written with rosbags.

Why rosbags and raw CDR: rosbag2_py is not on pip; `create_subscription(..., raw=True)` hands us
the exact serialized bytes, which go into the bag untouched (no deserialise/serialise round trip,
and the bag's type hashes equal rclpy's). `ros2 bag info/play` and Foxglove open the result.

Reliability: subscriptions are reliable (or best effort if a publisher only offers that) with a
deep queue, so at the control rate nothing is lost. On SIGINT/SIGTERM the bag is flushed and
closed (metadata.yaml written). A hard kill leaves the .mcap without its summary; messages of
every chunk already written (1 MiB chunks) stay readable with a streaming reader.

Checksums: rosbags' own MCAP storage writes every CRC as 0 ("absent"), so bytes damaged inside a
chunk go unseen by every reader. rosbags still writes the rosbag2 side (connections, metadata.yaml);
the MCAP file itself is written by the `mcap` library (`McapCrcStorage`), with a CRC-32 on every
chunk, on the data section and on the summary, which fdq-convert verifies.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from importlib.metadata import version
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapFileWriter
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from fdq_core.errors import FdqError
from fdq_ros.nodes.params import load_config, node_kwargs
from fdq_ros.nodes.runtime import run_node
from fdq_ros.spec.codec import message_class
from fdq_ros.spec.task_spec import TaskSpec, load_task_spec


def _has_header(cls: Any) -> bool:
    """Whether a message class starts with a std_msgs/Header (its CDR then starts with the stamp)."""
    return next(iter(cls.get_fields_and_field_types()), "") == "header"


class RecorderError(FdqError, RuntimeError):
    """The bag cannot be written (output exists, unknown type ...)."""


def _rosbags_qos(qos: QoSProfile) -> Any:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(sec=0, nsec=0)
    return Qos(
        history=QosHistory.KEEP_LAST, depth=qos.depth,
        reliability=QosReliability.RELIABLE if qos.reliability == ReliabilityPolicy.RELIABLE
        else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else QosDurability.VOLATILE,
        deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
        avoid_ros_namespace_conventions=False,
    )


CHUNK_SIZE = 1 << 20  # uncompressed bytes per MCAP chunk: what a hard kill can lose at most


class McapCrcStorage:
    """rosbags' storage-writer interface (what `rosbags.rosbag2.Writer` calls) over the `mcap`
    library's writer, so the file carries chunk, data-section and summary CRCs. The records are
    the ones rosbags writes (ros2 profile, one schema per type, channels with their offered QoS,
    the rosbag2 metadata record), so rosbags, mcap readers and `ros2 bag` read it unchanged."""

    def __init__(self, path: Path, compression: CompressionMode, chunk_size: int = CHUNK_SIZE,
                 index: bool = True) -> None:
        self.path = path / f"{path.name}.mcap"
        self._stream: IO[bytes] = self.path.open("xb")
        zstd = compression == CompressionMode.STORAGE
        self._mcap = McapFileWriter(
            self._stream, chunk_size=chunk_size,
            compression=CompressionType.ZSTD if zstd else CompressionType.NONE,
            index_types=IndexType.ALL if index else IndexType.NONE,
            enable_crcs=True, enable_data_crcs=True,
        )
        self._mcap.start(profile="ros2", library=f"fdq recorder, mcap {version('mcap')}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, int] = {}  # rosbags connection id -> mcap channel id

    def add_msgtype(self, connection: Any) -> None:
        msgdef = connection.msgdef
        encoding = "ros2idl" if msgdef.format.name == "IDL" else "ros2msg"
        self._schemas[connection.msgtype] = self._mcap.register_schema(
            connection.msgtype, encoding, msgdef.data.encode())

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        self._channels[connection.id] = self._mcap.register_channel(
            connection.topic, connection.ext.serialization_format, self._schemas[connection.msgtype],
            {"offered_qos_profiles": offered_qos_profiles})

    def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
        self._mcap.add_message(self._channels[connection.id], timestamp, bytes(data), timestamp)

    def close(self, version: int, metadata: str) -> None:
        """The last chunk, the rosbag2 metadata record, DataEnd (data CRC), summary, footer (summary CRC)."""
        del version  # rosbags passes the rosbag2 version; the metadata text carries it
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": metadata})
        self._mcap.finish()
        self._stream.close()

    def abort(self) -> None:
        """Close without summary and footer (what a killed recorder leaves)."""
        self._stream.close()


class _CrcWriter(Writer):
    """rosbags' rosbag2 writer with `McapCrcStorage` as its MCAP storage."""

    def __init__(self, path: Path, chunk_size: int, index: bool = True) -> None:
        super().__init__(path, version=9, storage_plugin=StoragePlugin.MCAP)
        factory = partial(McapCrcStorage, chunk_size=chunk_size, index=index)  # rosbags calls it as it calls a storage class
        self.STORAGE_PLUGINS = {StoragePlugin.MCAP: factory}  # type: ignore[dict-item]


class BagWriter:
    """A rosbag2 (MCAP storage) writer over rosbags, one connection per topic; no ROS needed."""

    def __init__(self, path: str | Path, compress: bool = True, chunk_size: int = CHUNK_SIZE,
                 index: bool = True) -> None:
        """`index` False: no chunk or message indexes (an unindexed MCAP, as some rosbag2 presets write):
        readers scan the file, and 16 bytes a message are saved (about 45% of a 100 Hz cell's bag)."""
        self.path = Path(path)
        if self.path.exists():
            raise RecorderError(f"bag {self.path} exists already: choose another output path or delete it")
        if not self.path.parent.is_dir():
            raise RecorderError(f"bag {self.path}: parent directory {self.path.parent} does not exist")
        self._writer = _CrcWriter(self.path, chunk_size, index)
        if compress:  # zstd MCAP chunks: readers decompress transparently
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()

        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def add_topic(self, topic: str, msgtype: str, qos: QoSProfile | None = None) -> None:
        if msgtype not in self._typestore.fielddefs:
            raise RecorderError(f"topic {topic}: unknown message type {msgtype!r}")
        offered = [_rosbags_qos(qos)] if qos is not None else []
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._typestore,
                                                               offered_qos_profiles=offered)
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        if self.closed:
            return
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1

    def set_custom_data(self, key: str, value: str) -> None:
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Flush the last chunk, write the MCAP summary and metadata.yaml. Idempotent."""
        if not self.closed:
            self.closed = True
            self._writer.close()


@dataclass
class RecorderConfig:
    """The recorder node's parameters (`ros2 run fdq_ros recorder --ros-args -p name:=value`)."""

    task: str = "lift"  # task name or spec path: its topics are recorded
    out: str = ""  # output bag directory (must not exist); default bags/<task>_<time>
    compress: bool = True  # zstd-compress the MCAP chunks
    qos_depth: int = 1000  # subscription queue depth (nothing lost at the control rate)
    extra_topics: list[str] = field(default_factory=list)  # more topics to record, as topic:pkg/msg/Type
    # one bag per episode: `out` is a folder of bags episode_000000, ...; an episode starts at each
    # split(t_ns) call (in-process: the collect tool passes the sim arm's resets) and a message goes to
    # the episode its header stamp (its receive time, if it has no header) falls in
    episode_bags: bool = False
    # MCAP chunk and message indexes; false: none (readers scan the file; about 45% smaller at 100 Hz)
    index: bool = True

    def __post_init__(self) -> None:
        if self.qos_depth < 1:
            raise ValueError(f"recorder: qos_depth is {self.qos_depth}: use 1 or more")
        for item in self.extra_topics:
            if ":" not in item:
                raise ValueError(f"recorder: extra_topics entry {item!r} must be topic:pkg/msg/Type")


class RecorderNode(Node):
    """Records the topics of a task spec (plus `extra_topics`) into a rosbag2 MCAP directory."""

    def __init__(self, spec: TaskSpec | None = None, config: RecorderConfig | None = None, **kwargs: Any) -> None:
        super().__init__("recorder", **node_kwargs(config, kwargs))
        self.config = c = load_config(self, RecorderConfig)
        out, self.compress, self.depth, extra = c.out, c.compress, c.qos_depth, c.extra_topics
        self.spec = spec if spec is not None else load_task_spec(c.task)
        topics = dict(self.spec.topics())
        for item in extra:
            t, ty = item.split(":", 1)
            topics[t] = ty
        if not out:
            out = f"bags/{self.spec.name}_{time.strftime('%Y%m%d_%H%M%S')}"
        self.episode_bags = c.episode_bags
        self.folder = Path(out)
        self._counts: dict[str, int] = {t: 0 for t in topics}
        self._bags: list[tuple[int, BagWriter]] = []  # episode bags still open: (start ns, writer), oldest first
        self.bag_paths: list[Path] = []
        # called after each message is written (a lock-step sim waiting for the recorder re-checks then)
        self.message_hooks: list[Callable[[], None]] = []
        self._stamped = {t: _has_header(message_class(ty))
                         for t, ty in topics.items()}
        self.topics = topics
        self._subs: dict[str, Any] = {}
        self._qos: dict[str, QoSProfile] = {}
        self._classes = {t: message_class(ty) for t, ty in topics.items()}
        for topic in topics:
            self._subscribe(topic, self._matching_qos(topic))
        self.writer: BagWriter | None = None  # the one bag (episode_bags: None, see split)
        if self.episode_bags:
            if self.folder.exists() and any(self.folder.iterdir()):
                raise RecorderError(f"{self.folder} exists and is not empty: choose another output folder")
            self.folder.mkdir(parents=True, exist_ok=True)
        else:
            self.writer = self._new_bag(self.folder)
        self._qos_timer = self.create_timer(1.0, self._check_qos)
        self.get_logger().info(f"recording {len(topics)} topics to {self.folder}"
                               + (" (one bag per episode)" if self.episode_bags else ""))

    def _new_bag(self, path: Path) -> BagWriter:
        writer = BagWriter(path, compress=self.compress, index=self.config.index)
        writer.set_custom_data("fdq.task", self.spec.name)
        if not self.episode_bags:  # one bag per episode: the caller keeps the spec once for the folder
            writer.set_custom_data("fdq.task_spec", self.spec.to_yaml())
        for topic, msgtype in self.topics.items():
            writer.add_topic(topic, msgtype, self._qos.get(topic))
        return writer

    @property
    def counts(self) -> dict[str, int]:
        return self._counts

    @property
    def path(self) -> Path:
        return self.folder

    def split(self, start_ns: int, name: str = "") -> Path:
        """Episode bags: the next episode starts at sim time `start_ns` (its bag, `name` or
        episode_<n>, opens now)."""
        if not self.episode_bags:
            raise RecorderError("split(): the recorder was not started with episode_bags")
        if self._bags and start_ns <= self._bags[-1][0]:
            raise RecorderError(f"split at {start_ns} ns is not after the current episode's start")
        path = self.folder / (name or f"episode_{len(self.bag_paths):06d}")
        self._bags.append((int(start_ns), self._new_bag(path)))
        self.bag_paths.append(path)
        return path

    def set_episode_data(self, start_ns: int, key: str, value: str) -> None:
        """Custom data (metadata.yaml) of the open episode bag that starts at `start_ns`."""
        for t0, writer in self._bags:
            if t0 == start_ns:
                writer.set_custom_data(key, value)

    def _episode_writer(self, topic: str, data: bytes, now_ns: int) -> BagWriter | None:
        """The open bag of the episode this message belongs to; bags two seconds behind the newest close."""
        if not self._bags:
            return None
        when = now_ns
        if self._stamped[topic] and len(data) >= 12:  # CDR: 4-byte encapsulation, header.stamp sec, nanosec
            when = int.from_bytes(data[4:8], "little", signed=True) * 1_000_000_000 + \
                int.from_bytes(data[8:12], "little")
        while len(self._bags) > 1 and now_ns > self._bags[1][0] + 2_000_000_000:
            self._bags.pop(0)[1].close()
        for t0, writer in reversed(self._bags):
            if when >= t0:
                return writer
        return self._bags[0][1]

    def _matching_qos(self, topic: str) -> QoSProfile:
        """Reliable unless a publisher only offers best effort; transient-local if all publishers are."""
        infos = self.get_publishers_info_by_topic(topic)
        reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
        if infos:
            if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
                reliability = ReliabilityPolicy.BEST_EFFORT
            if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
                durability = DurabilityPolicy.TRANSIENT_LOCAL
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth, reliability=reliability,
                          durability=durability)

    def _subscribe(self, topic: str, qos: QoSProfile) -> None:
        self._qos[topic] = qos
        self._subs[topic] = self.create_subscription(
            self._classes[topic], topic, partial(self._on_message, topic), qos, raw=True)

    def _check_qos(self) -> None:
        """A best-effort publisher that appears later cannot reach a reliable subscription: re-subscribe."""
        for topic, qos in list(self._qos.items()):
            if qos.reliability != ReliabilityPolicy.RELIABLE:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
                self.get_logger().warning(f"{topic}: a best-effort publisher appeared; re-subscribing best effort")
                self.destroy_subscription(self._subs[topic])
                self._subscribe(topic, self._matching_qos(topic))

    def _on_message(self, topic: str, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds  # sim time under use_sim_time (ros2 bag record --use-sim-time)
        writer = self.writer if not self.episode_bags else self._episode_writer(topic, data, now)
        if writer is None:
            return  # before the first episode
        writer.write(topic, now, data)
        self._counts[topic] += 1
        for hook in self.message_hooks:
            hook()

    def missing(self, expected: dict[str, int]) -> dict[str, int]:
        """Messages still to arrive, by topic, of the `expected` counts (empty: everything is in)."""
        counts = self.counts
        return {t: n - counts.get(t, 0) for t, n in expected.items() if counts.get(t, 0) < n}

    def close(self) -> None:
        """Stop recording and finish the bag (safe to call twice)."""
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        if self.writer is not None:
            self.writer.close()
        while self._bags:
            self._bags.pop(0)[1].close()

    def destroy_node(self) -> None:
        try:
            self.close()
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """`ros2 run fdq_ros recorder --ros-args -p task:=lift -p out:=bags/run1`; Ctrl-C or SIGTERM closes the bag."""
    run_node(RecorderNode, "recorder", args, on_exit=say_written)


def say_written(node: RecorderNode) -> None:
    print(f"recorder: wrote {sum(node.counts.values())} messages to {node.path}", file=sys.stderr)


if __name__ == "__main__":
    main()
