"""Stream decoded messages out of one bag, and say when the bag is damaged.

rosbags decodes from the message definitions stored in the bag, so converting needs neither rclpy nor
message packages. Messages are yielded one at a time (never collected), so memory does not grow with
the bag. Two kinds of damage are handled here, because readers treat them very differently:

- a truncated MCAP (recorder killed) makes rosbags refuse the whole file ("File end magic is
  invalid"); `salvage=True` reads the intact prefix record by record (fdq_ros.convert.salvage);
- bytes corrupted inside a chunk usually raise nothing at all when the writer left its CRC out
  (rosbags writes 0, "absent"): messages silently go missing, or decode to other values. So every
  CRC the file carries is verified: the data-section and summary CRCs when the bag is opened
  (`mcap_crc_problems`), each chunk's when it is decompressed (rosbags and the salvager check it);
  and without CRCs the remaining signal is the per-topic message count the bag's index/metadata
  promises vs what was read, so `BagReader` counts and `integrity_problems()` compares.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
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


class ChecksumBagError(CorruptBagError):
    """A CRC stored in the MCAP file does not match the bytes it covers."""


MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = 37  # opcode 1, length 8, summary_start 8, summary_offset_start 8, summary_crc 4, magic 8
_DATA_END = 13  # opcode 1, length 8, data_section_crc 4


def _crc_of(stream: Any, start: int, stop: int, block: int = 1 << 20) -> int:
    stream.seek(start)
    crc, left = 0, stop - start
    while left > 0:
        data = stream.read(min(block, left))
        if not data:
            break
        crc = zlib.crc32(data, crc)
        left -= len(data)
    return crc


def _footer(stream: Any, size: int) -> tuple[int, int] | None:
    """(summary_start, summary_crc) of a valid footer, None without one."""
    if size < len(MCAP_MAGIC) + _DATA_END + _FOOTER:
        return None
    stream.seek(size - _FOOTER)
    footer = stream.read(_FOOTER)
    if footer[0] != 0x02 or footer[-8:] != MCAP_MAGIC or struct.unpack_from("<Q", footer, 1)[0] != 20:
        return None
    summary_start, _offsets, summary_crc = struct.unpack_from("<QQI", footer, 9)
    return summary_start, summary_crc


def _data_end_crc(stream: Any, data_end_at: int) -> int | None:
    """The data-section CRC of the DataEnd record at `data_end_at` (0: not computed); None if no
    DataEnd record is there."""
    stream.seek(data_end_at)
    record = stream.read(_DATA_END)
    if len(record) == _DATA_END and record[0] == 0x0F and struct.unpack_from("<Q", record, 1)[0] == 4:
        return int(struct.unpack_from("<I", record, 9)[0])
    return None


def mcap_carries_crcs(path: Path) -> bool:
    """Whether the writer computed the file's CRCs (summary or data section; 0 means "not computed",
    what rosbags' own MCAP storage writes). Without them damage inside a chunk cannot be detected."""
    size = path.stat().st_size
    with path.open("rb") as stream:
        footer = _footer(stream, size)
        if footer is None:
            return False
        summary_start, summary_crc = footer
        data_end_at = (summary_start or size - _FOOTER) - _DATA_END
        return bool(summary_crc) or bool(data_end_at > 0 and _data_end_crc(stream, data_end_at))


def summary_crc_present(path: Path) -> bool:
    """The file has a summary guarded by a CRC (which `mcap_crc_problems` verifies)."""
    with path.open("rb") as stream:
        footer = _footer(stream, path.stat().st_size)
    return footer is not None and bool(footer[0]) and bool(footer[1])


def mcap_crc_problems(path: Path) -> list[str]:
    """The MCAP file's data-section and summary CRCs that do not match its bytes (one line each).

    A CRC of 0 means "not computed" (MCAP spec) and is skipped; so is a file without a valid footer
    (truncated: the readers report that). Chunk CRCs are checked where chunks are decompressed.
    Costs one sequential read of the file (the bag's sha256 reads it too, so it is in the page cache).
    """
    size = path.stat().st_size
    problems = []
    with path.open("rb") as stream:
        footer = _footer(stream, size)
        if footer is None:
            return []
        summary_start, summary_crc = footer
        footer_at = size - _FOOTER
        if summary_start and not len(MCAP_MAGIC) + _DATA_END <= summary_start <= footer_at:
            return [f"the footer's summary offset {summary_start} lies outside the file's {size} bytes"]
        if summary_crc:
            # The summary section and the footer up to (not including) its own CRC field.
            computed = _crc_of(stream, summary_start or footer_at, footer_at + 25)
            if computed != summary_crc:
                problems.append(f"the summary section fails its CRC check (stored {summary_crc:#010x}, "
                                f"computed {computed:#010x})")
        data_end_at = (summary_start or footer_at) - _DATA_END
        data_crc = _data_end_crc(stream, data_end_at)
        if data_crc is not None:
            if data_crc:
                computed = _crc_of(stream, 0, data_end_at)
                if computed != data_crc:
                    problems.append(f"the data section (messages, chunks, indexes) fails its CRC check "
                                    f"(stored {data_crc:#010x}, computed {computed:#010x})")
        elif summary_crc and not problems:
            problems.append(f"no DataEnd record at byte {data_end_at}, where the footer says the summary starts")
    return problems


@dataclass
class TopicCounts:
    """What the bag says it holds for a topic vs what was actually read."""

    msgtype: str
    expected: int | None  # None: the bag carries no count (salvaged file without a summary)
    read: int = 0
    undecodable: int = 0


def mcap_magic_problem(bag: BagInput) -> str | None:
    """What is wrong with an MCAP bag whose file does not start with the MCAP magic (None: nothing): it
    is no MCAP file at all (random bytes, another format renamed), which --salvage cannot help, unlike
    a file whose start is right and whose end is missing (a killed recorder)."""
    if bag.storage != "mcap":
        return None
    for file in bag.files:
        if file.suffix != ".mcap":  # a file-compressed split (.mcap.zstd): its first bytes are zstd's
            continue
        try:
            with open(file, "rb") as f:
                head = f.read(len(MCAP_MAGIC))
        except OSError:
            continue  # the reader says what is wrong with it
        if head != MCAP_MAGIC:
            what = "an empty file" if not head else "bad magic: its first bytes are not the MCAP file magic"
            where = f"{bag.label}:" if file == bag.path else f"{bag.label}: {file.name}"
            return (f"{where} not an MCAP file ({what}) -> give a rosbag2 directory, a .mcap or .db3 file, "
                    "or a folder holding bags")
    return None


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
        self.crc_problems: list[str] = []  # with salvage: the file-level CRC mismatches found
        self.unchecked: list[str] = []  # files whose damage no reader can detect (no CRCs, or sqlite3)
        self._summary_ok = False  # the first file's summary passed its CRC check (the salvager may use it)
        self._reader: AnyReader | None = None
        self._salvage_readers: list[McapSalvager] | None = None  # one per storage file, in order

    # -- opening -------------------------------------------------------------------------------
    def __enter__(self) -> BagReader:
        try:
            self.unchecked = [f.name for f in self.bag.files
                              if self.bag.storage != "mcap" or not mcap_carries_crcs(f)]
        except OSError as err:
            raise BagReadError(f"{self.bag.label}: cannot read it ({err})") from None
        if self.bag.storage == "mcap" and self._check_crcs():
            self._scan_salvage_topics()  # the summary (index, counts) is damaged: read record by record
            return self
        try:
            # a split recording without metadata.yaml: its files, merged by log time (sources.py)
            paths = list(self.bag.files) if not self.bag.has_metadata and len(self.bag.files) > 1 else [self.bag.path]
            reader = AnyReader(paths)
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

    def _check_crcs(self) -> bool:
        """Verify the files' data-section and summary CRCs: raise on a mismatch, or with salvage
        note it in `crc_problems`; True if a summary is damaged (its index must not be used)."""
        summary_damaged = False
        for file in self.bag.files:
            try:
                problems = mcap_crc_problems(file)
                verified = summary_crc_present(file)
            except OSError as err:
                raise BagReadError(f"{self.bag.label}: cannot read {file.name} ({err})") from None
            if problems and not self.salvage:
                raise ChecksumBagError(
                    f"{self.bag.label}: {file.name} is damaged: {'; '.join(problems)}. "
                    "Rerun with --salvage to convert the chunks that pass their own CRC, or restore the bag from a copy."
                )
            self.crc_problems += [f"{file.name}: {p}" for p in problems]
            damaged = any("summary" in p or "footer" in p for p in problems)
            summary_damaged |= damaged
            if file == self.bag.files[0]:  # the one the salvager reads
                self._summary_ok = verified and not damaged
        return summary_damaged

    def _open_failed(self, err: BaseException) -> None:
        what = " ".join(str(a) for a in err.args) or type(err).__name__
        not_mcap = mcap_magic_problem(self.bag)
        if not_mcap is not None:
            raise CorruptBagError(not_mcap) from None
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
                decoder = decoders.get(id(conn))  # (not conn.id: the files of a split each number from 1)
                if decoder is None:
                    msgdef = typestore.get_msgdef(conn.msgtype)
                    decoder = (self.counts[conn.topic], msgdef.deserialize_cdr_le, msgdef.cls)
                    decoders[id(conn)] = decoder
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
            if "checksum" in str(err).lower():  # rosbags: "Chunk checksum mismatch."
                raise ChecksumBagError(
                    f"{self.bag.label}: a chunk fails its CRC check ({err}); the bag is damaged. "
                    "Rerun with --salvage to skip the damaged chunks, or restore the bag from a copy."
                ) from None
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
    def _salvagers(self) -> list[McapSalvager]:
        """One salvager per storage file, in the bag's order (a split recording: the killed recorder's
        last file is the truncated one); only the first file's summary may stand in for its schemas."""
        if self._salvage_readers is None:
            compressed = self._metadata().get("compression_mode", "").lower() == "message"
            self._salvage_readers = [McapSalvager(f, message_compressed=compressed, use_summary=k == 0 and self._summary_ok)
                                     for k, f in enumerate(self.bag.files)]
        return self._salvage_readers

    def _salvage_info(self) -> SalvageInfo:
        """The salvagers' figures as one (per file where the bag has several)."""
        salvagers = self._salvagers()
        if len(salvagers) == 1:
            return salvagers[0].info
        infos = [(s.path.name, s.info) for s in salvagers]
        stops = [f"{name}: {i.stopped_because}" for name, i in infos if i.stopped_because not in ("", "end of file")]
        return SalvageInfo(bytes_total=sum(i.bytes_total for _n, i in infos), bytes_read=sum(i.bytes_read for _n, i in infos),
                           chunks_read=sum(i.chunks_read for _n, i in infos),
                           chunks_skipped=sum(i.chunks_skipped for _n, i in infos),
                           stopped_because="; ".join(stops) or "end of file",
                           damage=[f"{name}: {d}" for name, i in infos for d in i.damage])

    def _scan_salvage_topics(self) -> None:
        """Topics and types from the readable part of each file; expected counts only from metadata.yaml."""
        expected = self._expected_counts_from_metadata()
        for salvager in self._salvagers():
            for topic, msgtype in salvager.topics().items():
                self.topics[topic] = msgtype
                self.counts[topic] = TopicCounts(msgtype, expected.get(topic))
        if not self.topics:
            info = self._salvage_info()
            damage = "; ".join([*self.crc_problems, *info.damage[:3]])
            raise CorruptBagError(
                f"{self.bag.label}: nothing is salvageable: no intact chunk names a topic in the "
                f"{info.bytes_read} of {info.bytes_total} bytes read (stopped: {info.stopped_because}"
                + (f"; {damage}" if damage else "") + "). Restore the bag from a copy."
            )

    def _salvage_messages(self, topics: set[str]) -> Iterator[tuple[str, int, Any]]:
        counts = self.counts
        self.salvaged = self._salvage_info()
        for salvager in self._salvagers():  # file after file: a split's files follow each other in time
            for topic, log_time, msg in salvager.messages(topics):
                entry = counts[topic]
                entry.read += 1
                if msg is None:
                    entry.undecodable += 1
                    continue
                yield topic, log_time, msg
        self.salvaged = self._salvage_info()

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
