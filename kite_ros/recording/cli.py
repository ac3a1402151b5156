"""``kite-bag``: inspect and repair bags from the command line.

- ``kite-bag info <bag>`` prints what ``ros2 bag info`` prints, and, for a bag with ``/clock``
  (a sim-time or lockstep run, whose log times are wall clock), the sim-time duration beside the
  wall-clock one;
- ``kite-bag check <bag>`` reads every message and verifies the chunk CRCs;
- ``kite-bag recover <bag> [--output DIR]`` rebuilds a bag cut short by a killed recorder or a
  full disk, in place or into a new bag directory.

Errors are one line on stderr and exit status 1 (2 for a usage error), never a traceback.
"""

from __future__ import annotations

import argparse
import struct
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
    # whole seconds: ns / 1e9 rounds to microseconds, and x.9999995 s would print as x + 1
    when = datetime.fromtimestamp(ns // 10**9, tz=timezone.utc)
    milliseconds = (ns // 1_000_000) % 1000
    return f"{when:%b %d %Y %H:%M:%S}.{milliseconds:03d} ({ns // 10**9}.{ns % 10**9:09d})"


CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


def clock_ns(data: bytes) -> int:
    """The time (ns) in a serialized ``rosgraph_msgs/msg/Clock``: CDR ``int32 sec, uint32 nanosec``.

    The 4-byte encapsulation header says the byte order (``00 01``: little-endian, ``00 00``:
    big-endian); the two fields follow it, aligned. :class:`BagError` if the bytes are not one.
    """
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise BagError(f"{CLOCK_TOPIC}: {len(data)}-byte message is not a CDR Clock")
    sec, nanosec = struct.unpack_from("<iI" if data[1] else ">iI", data, 4)
    if nanosec >= 10**9:
        raise BagError(f"{CLOCK_TOPIC}: nanosec {nanosec} out of range")
    return sec * 10**9 + nanosec


def _sim_time_range(bag: BagReader) -> tuple[int, int] | None:
    """First and last ``/clock`` time (ns) of the bag, or None if it has no ``/clock``."""
    if not any(t.name == CLOCK_TOPIC and t.type == CLOCK_TYPE for t in bag.topics):
        return None
    try:
        times = [clock_ns(message.data) for message in bag.messages([CLOCK_TOPIC])]
    except BagError as exc:
        raise BagError(f"{bag.path}: {exc}") from exc
    return (min(times), max(times)) if times else None


def _seconds(ns: int) -> str:
    return f"{ns // 10**9}.{ns % 10**9:09d} s"


def info_text(path: str) -> str:
    """Summarise a bag as ``ros2 bag info`` does."""
    with BagReader(path) as bag:
        size = sum(path.stat().st_size for path in bag.storage_paths)
        names = [path.name for path in bag.storage_paths]
        lines = [
            "Files:             " + "\n                   ".join(names),
            f"Bag size:          {_human_size(size)}",
            "Storage id:        mcap",
            f"ROS Distro:        {bag.metadata.ros_distro if bag.metadata else 'unknown'}",
            f"Duration:          {bag.duration_ns / 1e9:.9f}s",
        ]
        sim = _sim_time_range(bag)
        if sim is not None:
            lines.append(f"Sim duration:      {(sim[1] - sim[0]) / 1e9:.9f}s ({CLOCK_TOPIC} "
                         f"{_seconds(sim[0])} to {_seconds(sim[1])}; Duration is wall clock)")
        lines += [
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
    rec.add_argument("--output", metavar="DIR", default=None,
                     help="write the recovered bag to this new directory and leave the original "
                          "as it is (default: in place, the original kept as *.orig)")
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
            report = recover(args.bag, compression=args.compression, output=args.output)
            where = (f"file cut at byte {report.truncated_at}" if report.truncated_at is not None
                     else "file ended on a record boundary")
            kept = ("original left as it was" if args.output is not None else
                    "original kept as " + ", ".join(p.name for p in report.originals))
            print(f"recovered {report.recovered_messages} messages on {len(report.topics)} topics "
                  f"from {report.complete_chunks} complete chunks ({where}; "
                  f"{report.damaged_chunks} damaged chunks skipped) into {report.bag}; {kept}")
    except (BagError, OSError) as exc:
        print("kite-bag: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
