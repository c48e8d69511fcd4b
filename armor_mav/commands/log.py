"""``armor-mav log recover``: rewrite a flight log cut short (kill -9, power loss) into a valid MCAP file.

A log whose writer died has no summary or footer, and its tail may be a torn chunk: ``armor-mav
replay`` reads it, but the standard MCAP readers (``mcap.reader.make_reader``, Foxglove) refuse it.
``recover`` copies every record it can read (schemas, channels, messages with their times and
sequence numbers, metadata) in file order into a new file with a summary and footer.
"""

from __future__ import annotations

import argparse
import struct
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from armor_mav.flightlog import iter_records


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("log", help="flight log tools: recover a log cut short by a crash")
    tools = p.add_subparsers(dest="log_command", metavar="TOOL", required=True)
    r = tools.add_parser("recover", help="rewrite every whole message of a cut MCAP log into a valid file")
    r.add_argument("file", help="the cut flight log")
    r.add_argument("out", help="where the valid copy goes (must not exist)")
    r.set_defaults(func=run_recover)


def recover(src: str | Path, dst: str | Path) -> dict:
    """Copy every readable record of ``src`` into a new, valid MCAP file ``dst``; what was copied."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise FileNotFoundError(f"no such flight log: {src}")
    if dst.exists():
        raise ValueError(f"{dst} exists: recover writes a new file")
    counts = {"messages": 0, "channels": 0, "metadata": 0, "complete": False, "stopped": None}
    schemas: dict[int, int] = {}  # id in src -> id in dst
    channels: dict[int, int] = {}
    with open(dst, "xb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="armor-mav log recover")
        try:
            for rec in iter_records(src):
                if isinstance(rec, Schema) and rec.id not in schemas:
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channels:
                    channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                          schemas.get(rec.schema_id, 0), dict(rec.metadata))
                    counts["channels"] += 1
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    w.add_message(channels[rec.channel_id], log_time=rec.log_time, data=rec.data,
                                  publish_time=rec.publish_time, sequence=rec.sequence)
                    counts["messages"] += 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                    counts["metadata"] += 1
            counts["complete"] = True
        except (McapError, struct.error, EOFError, ValueError) as e:
            counts["stopped"] = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        w.finish()
    if not counts["messages"] and not counts["metadata"]:
        dst.unlink()
        raise ValueError(f"{src} holds no readable MCAP records ({counts['stopped'] or 'empty'})")
    return counts


def run_recover(args: argparse.Namespace) -> int:
    c = recover(args.file, args.out)
    how = "the file was whole" if c["complete"] else f"read stopped at the torn tail ({c['stopped']})"
    print(f"{args.out}: {c['messages']} messages on {c['channels']} channels, {c['metadata']} metadata records; {how}")
    return 0
