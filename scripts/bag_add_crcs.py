"""Rewrite a rosbag2 MCAP bag with every CRC (chunk, data section, summary), the same records in the
same order: for bags written without them (rosbags' own MCAP storage writes each CRC as 0), whose
damage no reader can detect. The other files of the bag directory (metadata.yaml, ...) are copied.

    scripts/venv.sh python scripts/bag_add_crcs.py SRC_BAG DST_BAG

DST_BAG must not exist. Check afterwards that both convert to the same dataset (the README of
bags/ says how the shipped bags were checked).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from importlib.metadata import version
from pathlib import Path

import mcap.records as records
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

CHUNK_SIZE = 1 << 20  # the recorder's


def rewrite(src: Path, dst: Path) -> int:
    """Copy the records of MCAP file `src` into `dst` with CRCs; the number of messages copied."""
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages = 0
    compression = CompressionType.ZSTD
    with src.open("rb") as stream:  # the chunks' compression, to keep it
        for rec in StreamReader(stream, skip_magic=False, emit_chunks=True).records:
            if isinstance(rec, records.Chunk):
                compression = CompressionType.ZSTD if rec.compression == "zstd" else \
                    CompressionType.LZ4 if rec.compression == "lz4" else CompressionType.NONE
                break
    with src.open("rb") as stream, dst.open("xb") as out:
        writer = Writer(out, chunk_size=CHUNK_SIZE, compression=compression, enable_crcs=True, enable_data_crcs=True)
        for rec in StreamReader(stream, skip_magic=False).records:
            if isinstance(rec, records.Header):
                writer.start(profile=rec.profile, library=f"{rec.library}; CRCs added with mcap {version('mcap')}")
            elif isinstance(rec, records.Schema):
                schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, records.Channel):
                channels[rec.id] = writer.register_channel(rec.topic, rec.message_encoding,
                                                           schemas.get(rec.schema_id, 0), rec.metadata)
            elif isinstance(rec, records.Message):
                writer.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                messages += 1
            elif isinstance(rec, records.Metadata):
                writer.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, records.Attachment):
                writer.add_attachment(rec.log_time, rec.create_time, rec.name, rec.media_type, rec.data)
        writer.finish()
    return messages


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bag_add_crcs", description=__doc__.split("\n\n")[0])
    p.add_argument("src", type=Path, help="rosbag2 directory with MCAP storage")
    p.add_argument("dst", type=Path, help="directory to write (must not exist)")
    args = p.parse_args(argv)
    mcaps = sorted(args.src.glob("*.mcap"))
    if not mcaps:
        print(f"bag_add_crcs: {args.src} has no .mcap file", file=sys.stderr)
        return 2
    if args.dst.exists():
        print(f"bag_add_crcs: {args.dst} exists already: choose another path", file=sys.stderr)
        return 2
    args.dst.mkdir(parents=True)
    for item in sorted(args.src.iterdir()):
        if item.suffix == ".mcap":
            n = rewrite(item, args.dst / item.name)
            print(f"{item} -> {args.dst / item.name}: {n} messages")
        elif item.is_file():
            shutil.copy2(item, args.dst / item.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
