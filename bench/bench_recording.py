"""Bag writer throughput against the plain ``mcap`` writer, measured in the same run.

    .venv/bin/python bench/bench_recording.py [--messages N] [--repeat R]

For each payload size, N messages go into a bag through :class:`kite_ros.recording.BagWriter`
(topic bookkeeping, rosbag2 metadata, unbuffered chunk writes, ``metadata.yaml``) and through
``mcap.writer.Writer`` alone with the same chunk size and compression (the baseline). Each is run
R times; the best time counts (the machine is shared and noisy). Reported: messages/s, MB/s and
the ratio ours / baseline. Target: >= 20,000 small messages/s.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from kite_ros.recording import BagWriter, message_definition
from kite_ros.recording.storage_mcap import DEFAULT_CHUNK_SIZE

SIZES = (16, 256, 4096, 65536)
TYPE = "std_msgs/msg/ByteMultiArray"


def payload(size: int) -> bytes:
    """A CDR-looking payload of ``size`` bytes (compressible like real telemetry, not zeros)."""
    return bytes((i * 7 + i // 13) % 251 for i in range(size))


def run_ours(directory: Path, data: bytes, count: int, compression: str) -> float:
    start = time.perf_counter()
    with BagWriter(directory / "ours", compression=compression) as bag:
        bag.add_topic("/bench", TYPE)
        write = bag.write
        for i in range(count):
            write("/bench", data, 1_000_000_000 + i * 1000, 1_000_000_000 + i * 1000)
    return time.perf_counter() - start


def run_baseline(directory: Path, data: bytes, count: int, compression: str) -> float:
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
             "none": CompressionType.NONE}
    definition = message_definition(TYPE)
    start = time.perf_counter()
    with open(directory / "baseline.mcap", "wb") as stream:
        writer = Writer(stream, chunk_size=DEFAULT_CHUNK_SIZE, compression=kinds[compression])
        writer.start(profile="ros2", library="bench")
        schema = writer.register_schema(TYPE, definition.encoding, definition.text.encode())
        channel = writer.register_channel("/bench", "cdr", schema)
        add = writer.add_message
        for i in range(count):
            add(channel, 1_000_000_000 + i * 1000, data, 1_000_000_000 + i * 1000)
        writer.finish()
    return time.perf_counter() - start


def best_of(repeat: int, function, *args) -> float:
    times = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="kite_bench-") as tmp:
            times.append(function(Path(tmp), *args))
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=50_000, help="messages per small run")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    args = parser.parse_args()
    print(f"compression {args.compression}, chunk {DEFAULT_CHUNK_SIZE} B, best of {args.repeat}")
    print(f"{'size B':>7} {'messages':>9} {'ours msg/s':>11} {'mcap msg/s':>11} "
          f"{'ours MB/s':>10} {'ratio':>6}")
    for size in SIZES:
        # Keep the data volume per run bounded for the big payloads.
        count = max(500, min(args.messages, 200_000_000 // size))
        data = payload(size)
        ours = best_of(args.repeat, run_ours, data, count, args.compression)
        base = best_of(args.repeat, run_baseline, data, count, args.compression)
        print(f"{size:>7} {count:>9} {count / ours:>11,.0f} {count / base:>11,.0f} "
              f"{count * size / ours / 1e6:>10.1f} {base / ours:>6.2f}")


if __name__ == "__main__":
    main()
