"""Stream decoded messages out of one bag, and say when the bag is damaged.

rosbags decodes from the message definitions stored in the bag, so converting needs neither rclpy nor
message packages. Messages are yielded one at a time (never collected), so memory does not grow with
the bag. Two kinds of damage are handled here, because readers treat them very differently:

- a truncated MCAP (recorder killed) makes rosbags refuse the whole file ("File end magic is
  invalid"); `salvage=True` reads the intact prefix record by record (fdq_ros.convert.salvage);
- bytes corrupted inside a chunk usually raise nothing at all: messages silently go missing. The only
  reliable signal is the per-topic message count the bag's index/metadata promises vs what was read,
  so `BagReader` counts and `integrity_problems()` compares.
"""

from __future__ import annotations

import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from typing import Any

import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.serde import SerdeError

from fdq_core.errors import FdqError
from fdq_ros.convert.salvage import McapSalvager, SalvageInfo
from fdq_ros.convert.sources import BagInput

TRUNCATION_MARKERS = ("end magic", "magic is invalid", "unexpected end", "could not read", "eof")


class BagReadError(FdqError):
    """A bag could not be read."""


class TruncatedBagError(BagReadError):
    """The MCAP file ends early (writer killed); its index and footer are missing."""


class CorruptBagError(BagReadError):
    """The bag's bytes are damaged: a record failed to parse or messages are missing."""


@dataclass
class TopicCounts:
    """What the bag says it holds for a topic vs what was actually read."""

    msgtype: str
    expected: int | None  # None: the bag carries no count (salvaged file without a summary)
    read: int = 0
    undecodable: int = 0


def _is_truncation(err: BaseException) -> bool:
    text = " ".join(str(a) for a in err.args).lower()
    return any(marker in text for marker in TRUNCATION_MARKERS)


class BagReader:
    """Open one bag (context manager), list its topics, stream decoded messages of some topics."""

    def __init__(self, bag: BagInput, *, salvage: bool = False) -> None:
        self.bag = bag
        self.salvage = salvage
        self.topics: dict[str, str] = {}  # topic -> msgtype
        self.counts: dict[str, TopicCounts] = {}
        self.salvaged: SalvageInfo | None = None
        self._reader: AnyReader | None = None
        self._salvage_reader: McapSalvager | None = None

    # -- opening -------------------------------------------------------------------------------
    def __enter__(self) -> BagReader:
        try:
            reader = AnyReader([self.bag.path])
            reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError) as err:
            self._open_failed(err)
            return self
        for name, info in reader.topics.items():
            self.topics[name] = info.msgtype or "?"
            self.counts[name] = TopicCounts(info.msgtype or "?", int(info.msgcount))
        if self.salvage and self.bag.storage == "mcap":
            # Damage may only show mid-stream, where rosbags cannot resume: read record by record.
            reader.close()
        else:
            self._reader = reader
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _open_failed(self, err: BaseException) -> None:
        what = " ".join(str(a) for a in err.args) or type(err).__name__
        if self.bag.storage == "mcap" and _is_truncation(err):
            if not self.salvage:
                raise TruncatedBagError(
                    f"{self.bag.label}: the MCAP file is truncated ({what}); the recorder was "
                    "probably killed. Rerun with --salvage to convert the readable prefix."
                ) from None
            self._scan_salvage_topics()
            return
        if self.bag.storage == "mcap" and self.salvage:
            self._scan_salvage_topics()
            return
        raise CorruptBagError(
            f"{self.bag.label}: cannot open the bag ({what}). "
            + (
                "Rerun with --salvage to recover what is readable."
                if self.bag.storage == "mcap"
                else "The sqlite3 file is damaged; restore it from a copy."
            )
        ) from None

    # -- reading -------------------------------------------------------------------------------
    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time ns, decoded message) of `topics`, in log-time order (file order when
        salvaging). Plain tuples: this is the converter's innermost loop."""
        if self._reader is None:
            yield from self._salvage_messages(set(topics))
            return
        reader = self._reader
        conns = [c for c in reader.connections if c.topic in topics]
        if not conns:
            return
        typestore = reader.typestore
        # One bag path -> one rosbags Reader: iterate it directly (AnyReader only adds a heap merge).
        source = (
            reader.readers[0].messages(connections=conns)
            if len(reader.readers) == 1
            else reader.messages(connections=conns)
        )
        decoders: dict[int, tuple[TopicCounts, Any, Any]] = {}
        try:
            for conn, log_time, raw in source:
                decoder = decoders.get(conn.id)
                if decoder is None:
                    msgdef = typestore.get_msgdef(conn.msgtype)
                    decoder = (self.counts[conn.topic], msgdef.deserialize_cdr_le, msgdef.cls)
                    decoders[conn.id] = decoder
                entry, decode_le, cls = decoder
                entry.read += 1
                try:
                    # Typestore.deserialize_cdr's checks, with its per-message type lookup hoisted.
                    if len(raw) >= 4 and raw[0] == 0 and raw[1] == 1:
                        msg, pos = decode_le(raw[4:], 0, cls, typestore)
                        if pos + 4 + 3 < len(raw):
                            raise SerdeError(f"CDR message size mismatch for {conn.msgtype!r}.")
                    else:
                        msg = typestore.deserialize_cdr(raw, conn.msgtype)
                except (SerdeError, struct.error, UnicodeDecodeError, ValueError, IndexError) as err:
                    entry.undecodable += 1
                    if not self.salvage:
                        raise CorruptBagError(
                            f"{self.bag.label}: a {conn.msgtype} message on {conn.topic} at log time "
                            f"{log_time} ns does not decode ({err}); the bag is corrupted. "
                            "Rerun with --salvage to skip undecodable messages."
                        ) from None
                    continue
                yield conn.topic, log_time, msg
        except (CorruptBagError, GeneratorExit):
            raise
        except Exception as err:  # noqa: BLE001 - damaged bytes raise anything from struct to zstd
            raise CorruptBagError(
                f"{self.bag.label}: reading stopped on damaged data ({type(err).__name__}: {err}). "
                + (
                    "Rerun with --salvage to recover the readable chunks."
                    if self.bag.storage == "mcap"
                    else "Restore the file from a copy."
                )
            ) from None

    def integrity_problems(self, topics: Collection[str]) -> list[str]:
        """Per-topic mismatches between the promised and the read message counts."""
        problems = []
        for topic in sorted(topics):
            entry = self.counts.get(topic)
            if entry is None or entry.expected is None:
                continue
            if entry.read != entry.expected:
                problems.append(
                    f"{topic}: {entry.expected} messages in the bag's index, {entry.read} read"
                )
            if entry.undecodable:
                problems.append(f"{topic}: {entry.undecodable} messages did not decode")
        return problems

    # -- salvage (MCAP only) -------------------------------------------------------------------
    def _salvager(self) -> McapSalvager:
        if self._salvage_reader is None:
            compressed = self._metadata().get("compression_mode", "").lower() == "message"
            self._salvage_reader = McapSalvager(self.bag.files[0], message_compressed=compressed)
        return self._salvage_reader

    def _scan_salvage_topics(self) -> None:
        """Topics and types from the readable prefix; expected counts only from metadata.yaml."""
        expected = self._expected_counts_from_metadata()
        for topic, msgtype in self._salvager().topics().items():
            self.topics[topic] = msgtype
            self.counts[topic] = TopicCounts(msgtype, expected.get(topic))

    def _salvage_messages(self, topics: set[str]) -> Iterator[tuple[str, int, Any]]:
        salvager = self._salvager()
        self.salvaged = salvager.info
        counts = self.counts
        for topic, log_time, msg in salvager.messages(topics):
            entry = counts[topic]
            entry.read += 1
            if msg is None:
                entry.undecodable += 1
                continue
            yield topic, log_time, msg
        self.salvaged = salvager.info

    def _metadata(self) -> dict[str, Any]:
        """rosbag2_bagfile_information of metadata.yaml, {} without one (or if unreadable)."""
        if not self.bag.has_metadata:
            return {}

        try:
            meta = yaml.safe_load((self.bag.path / "metadata.yaml").read_text())
            return dict(meta["rosbag2_bagfile_information"])
        except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
            return {}

    def _expected_counts_from_metadata(self) -> dict[str, int]:
        try:
            info = self._metadata().get("topics_with_message_count", [])
            return {x["topic_metadata"]["name"]: int(x["message_count"]) for x in info}
        except (KeyError, TypeError, ValueError):
            return {}
