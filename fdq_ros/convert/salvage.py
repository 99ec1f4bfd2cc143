"""Read what is still readable of a damaged MCAP file, record by record.

rosbags' MCAP reader needs the summary at the end of the file, so a recording whose writer was
killed (no footer: "File end magic is invalid") is refused whole. The `mcap` library's stream
reader walks the records from the start instead; here every intact chunk is used, a chunk that
fails its CRC or decompression is skipped (and named in `SalvageInfo.damage`), and reading stops
where the file stops making sense.
Messages are decoded from the schemas found in the file itself, as rosbags would.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

MAX_DAMAGE_LINES = 20


@dataclass
class SalvageInfo:
    """How much of a damaged file was recovered."""

    bytes_total: int
    bytes_read: int = 0
    chunks_read: int = 0
    chunks_skipped: int = 0
    stopped_because: str = ""
    damage: list[str] = field(default_factory=list)  # one line per skipped chunk (the first MAX_DAMAGE_LINES)


@dataclass
class _State:
    typestore: Any
    schemas: dict[int, str] = field(default_factory=dict)  # schema id -> message type
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)  # id -> (topic, msgtype)


class McapSalvager:
    """`topics()` from the readable part; `messages(topics)` yields (topic, log ns, msg or None).

    None marks a message that did not decode (counted by the caller). `message_compressed`:
    rosbag2's per-message zstd compression, which rosbags undoes but the stream reader does not.
    `use_summary`: take the schemas and channels from the file's summary too (pass it only when the
    summary passed its CRC check): writers put them in the first chunk, so when that chunk is
    damaged, the summary's copies still let every other chunk decode.
    """

    def __init__(self, path: Path, message_compressed: bool = False, use_summary: bool = False) -> None:
        self.path = path
        self.info = SalvageInfo(bytes_total=path.stat().st_size)
        self._use_summary = use_summary
        self._unzstd = None
        if message_compressed:
            self._unzstd = zstandard.ZstdDecompressor().decompress

    def topics(self) -> dict[str, str]:
        """topic -> message type of every channel in the readable part (nothing decoded)."""
        state = self._new_state()
        for _item in self._records(state, decode=None):
            pass
        return {topic: msgtype for topic, msgtype in state.channels.values()}

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        """Messages of `topics` in file order (chunks are written in time order)."""
        self.info = SalvageInfo(bytes_total=self.info.bytes_total)
        yield from self._records(self._new_state(), decode=set(topics))

    def _new_state(self) -> _State:
        state = _State(typestore=get_typestore(Stores.EMPTY))
        if self._use_summary:
            try:
                with self.path.open("rb") as stream:
                    summary = SeekingReader(stream).get_summary()
            except Exception:  # noqa: BLE001 - no usable summary: the chunks' own copies only
                summary = None
            if summary is not None:
                for schema in summary.schemas.values():
                    self._register_schema(state, schema)
                for channel in summary.channels.values():
                    self._handle_channel(state, channel)
        return state

    @staticmethod
    def _handle_channel(state: _State, channel: Channel) -> None:
        state.channels[channel.id] = (channel.topic, state.schemas.get(channel.schema_id, "?"))

    @staticmethod
    def _register_schema(state: _State, schema: Any) -> None:
        state.schemas[schema.id] = schema.name
        text = schema.data.decode(errors="replace")
        try:
            types = get_types_from_idl(text) if schema.encoding == "ros2idl" else get_types_from_msg(text, schema.name)
            state.typestore.register(types)
        except Exception:  # noqa: BLE001 - a damaged schema leaves its topic undecodable
            pass

    def _handle(self, state: _State, record: Any, decode: set[str] | None) -> Iterator[tuple[str, int, Any]]:
        if isinstance(record, Schema):
            self._register_schema(state, record)
        elif isinstance(record, Channel):
            self._handle_channel(state, record)
        elif isinstance(record, McapMessage) and decode is not None:
            channel = state.channels.get(record.channel_id)
            if channel is None or channel[0] not in decode:
                return
            topic, msgtype = channel
            try:
                data = self._unzstd(record.data) if self._unzstd is not None else record.data
                msg = state.typestore.deserialize_cdr(data, msgtype)
            except Exception:  # noqa: BLE001 - damaged payloads raise anything
                msg = None
            yield topic, record.log_time, msg

    def _records(self, state: _State, decode: set[str] | None) -> Iterator[tuple[str, int, Any]]:
        info = self.info
        with self.path.open("rb") as stream:
            records = StreamReader(stream, emit_chunks=True, record_size_limit=1 << 30).records
            while True:
                start = stream.tell()
                try:
                    record = next(records)
                except StopIteration:
                    info.stopped_because = "end of file"
                    break
                except Exception as err:  # noqa: BLE001 - a truncated tail raises anything
                    info.stopped_because = f"{type(err).__name__}: {err}"
                    break
                info.bytes_read = stream.tell()
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception as err:  # noqa: BLE001 - a damaged chunk is skipped, not fatal
                        info.chunks_skipped += 1
                        if len(info.damage) < MAX_DAMAGE_LINES:
                            why = "fails its CRC check" if isinstance(err, CRCValidationError) else (
                                f"does not decompress ({type(err).__name__}: {err})")
                            info.damage.append(f"chunk at byte {start} {why}: skipped")
                        continue
                    info.chunks_read += 1
                    for sub in inner:
                        yield from self._handle(state, sub, decode)
                else:
                    yield from self._handle(state, record, decode)
