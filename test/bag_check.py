"""Read a rosbag2 MCAP bag two independent ways (rosbags, and mcap + mcap_ros2) for assertions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


def read_rosbags(path: Path) -> tuple[dict[str, list[tuple[int, Any]]], dict[str, int]]:
    """topic -> [(log time ns, deserialised msg)], and topic -> message count from metadata."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list[tuple[int, Any]]] = {}
    with Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return out, counts


def read_mcap(path: Path) -> dict[str, list[Any]]:
    """topic -> [decoded msg] with the independent mcap + mcap_ros2 reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = list(Path(path).glob("*.mcap"))
    assert len(files) == 1, files
    out: dict[str, list[Any]] = {}
    with files[0].open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(decoded)
    return out


def metadata(path: Path) -> dict:
    return yaml.safe_load((Path(path) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
