"""``kite-bag``: inspect and repair bags from the command line.

``kite-bag info <bag>`` prints what ``ros2 bag info`` prints; ``kite-bag check <bag>`` reads every
message and verifies the chunk CRCs; ``kite-bag recover <bag>`` rebuilds a bag cut short by a
killed recorder. Errors are one line on stderr and exit status 1 (2 for a
usage error), never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from datetime import datetime, timezone

from kite_ros.recording.bag import BagReader, recover
from kite_ros.recording.errors import BagError


def _human_size(size: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{int(size)} B"
        size /= 1024
    raise AssertionError("unreachable")


def _stamp(ns: int) -> str:
    when = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
    milliseconds = (ns // 1_000_000) % 1000
    return f"{when:%b %d %Y %H:%M:%S}.{milliseconds:03d} ({ns // 10**9}.{ns % 10**9:09d})"


def info_text(path: str) -> str:
    """Summarise a bag as ``ros2 bag info`` does."""
    with BagReader(path) as bag:
        size = bag.storage_path.stat().st_size
        lines = [
            f"Files:             {bag.storage_path.name}",
            f"Bag size:          {_human_size(size)}",
            "Storage id:        mcap",
            f"ROS Distro:        {bag.metadata.ros_distro if bag.metadata else 'unknown'}",
            f"Duration:          {bag.duration_ns / 1e9:.9f}s",
            f"Start:             {_stamp(bag.start_time_ns)}",
            f"End:               {_stamp(bag.end_time_ns)}",
            f"Messages:          {bag.message_count}",
        ]
        width = max((len(t.name) for t in bag.topics), default=0)
        for index, topic in enumerate(bag.topics):
            label = "Topic information: " if index == 0 else " " * 19
            lines.append(
                f"{label}Topic: {topic.name:<{width}} | Type: {topic.type} | "
                f"Count: {topic.message_count} | Serialization Format: "
                f"{topic.metadata.serialization_format}"
            )
        if not bag.topics:
            lines.append("Topic information: ")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``kite-bag``."""
    parser = argparse.ArgumentParser(prog="kite-bag", description=__doc__.splitlines()[0])
    verbs = parser.add_subparsers(dest="verb", required=True)
    info = verbs.add_parser("info", help="print a bag's topics, counts and time range")
    info.add_argument("bag", help="bag directory (or its .mcap file)")
    check = verbs.add_parser("check", help="read every message, verifying chunk CRCs")
    check.add_argument("bag", help="bag directory (or its .mcap file)")
    rec = verbs.add_parser("recover", help="rebuild a bag cut short, from its complete chunks")
    rec.add_argument("bag", help="bag directory (or its .mcap file)")
    rec.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    args = parser.parse_args(argv)
    try:
        if args.verb == "info":
            print(info_text(args.bag))
        elif args.verb == "check":
            with BagReader(args.bag) as bag:
                count = sum(1 for _ in bag.messages())
                if count != bag.message_count:
                    raise BagError(f"{args.bag}: read {count} messages, the summary says "
                                   f"{bag.message_count}")
            print(f"{args.bag}: {count} messages, all chunks intact")
        else:
            report = recover(args.bag, compression=args.compression)
            where = (f"file cut at byte {report.truncated_at}" if report.truncated_at is not None
                     else "file ended on a record boundary")
            print(f"recovered {report.recovered_messages} messages on {len(report.topics)} topics "
                  f"from {report.complete_chunks} complete chunks ({where}; "
                  f"{report.damaged_chunks} damaged chunks skipped) into {report.bag}; "
                  f"original kept as {report.original.name}")
    except (BagError, OSError) as exc:
        print("kite-bag: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
