"""Read what is still readable of a damaged MCAP file, record by record.

rosbags' MCAP reader needs the summary at the end of the file, so a recording whose writer was
killed (no footer: "File end magic is invalid") is refused whole. The `mcap` library's stream
reader walks the records from the start instead; here every intact chunk is used, a chunk that
fails its CRC or decompression is skipped, and reading stops where the file stops making sense.
Messages are decoded from the schemas found in the file itself, as rosbags would.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.records import Channel, Chunk, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore


@dataclass
class SalvageInfo:
    """How much of a damaged file was recovered."""

    bytes_total: int
    bytes_read: int = 0
    chunks_read: int = 0
    chunks_skipped: int = 0
    stopped_because: str = ""


@dataclass
class _State:
    typestore: Any
    schemas: dict[int, str] = field(default_factory=dict)  # schema id -> message type
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)  # id -> (topic, msgtype)


class McapSalvager:
    """`topics()` from the readable part; `messages(topics)` yields (topic, log ns, msg or None).

    None marks a message that did not decode (counted by the caller). `message_compressed`:
    rosbag2's per-message zstd compression, which rosbags undoes but the stream reader does not.
    """

    def __init__(self, path: Path, message_compressed: bool = False) -> None:
        self.path = path
        self.info = SalvageInfo(bytes_total=path.stat().st_size)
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

    @staticmethod
    def _new_state() -> _State:
        return _State(typestore=get_typestore(Stores.EMPTY))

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
            state.channels[record.id] = (record.topic, state.schemas.get(record.schema_id, "?"))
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
                    except Exception:  # noqa: BLE001 - a damaged chunk is skipped, not fatal
                        info.chunks_skipped += 1
                        continue
                    info.chunks_read += 1
                    for sub in inner:
                        yield from self._handle(state, sub, decode)
                else:
                    yield from self._handle(state, record, decode)
