"""The bag writer's memory: what it keeps per file, that a split frees it; the recorder's trim.

A one-file MCAP must keep one Chunk Index record per chunk until its summary is written; a split
bag finalises each file and must then hold only the current file's. Both are checked by the
bytes held (against the records the finished file holds) and by tracemalloc: the allocations of
the writer's code (mcap and ``kite_ros.recording``) may grow by the index and nothing else.
"""

from __future__ import annotations

import ctypes
import gc
import tracemalloc
import weakref
from pathlib import Path

import mcap
import pytest
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader

import kite_ros.recording
from kite_ros.recording import BagWriter

TOPICS = [f"/memory_{i}" for i in range(10)]
PAYLOAD = bytes(range(256))
PER_CHUNK = 6
"""Messages per topic and chunk (the suite's rate gives 56; the index does not depend on it)."""


def _open(path: Path, **split: int) -> BagWriter:
    bag = BagWriter(path, **split)
    for name in TOPICS:
        bag.add_topic(name, "std_msgs/msg/UInt8MultiArray")
    return bag


def _write_chunks(bag: BagWriter, chunks: int, start_ns: int) -> int:
    """``chunks`` chunks of one second each (the recorder's flush_period_s); the next time."""
    step_ns = 1_000_000_000 // (PER_CHUNK * len(TOPICS))
    for second in range(chunks):
        time_ns = start_ns + second * 1_000_000_000
        for _ in range(PER_CHUNK):
            for name in TOPICS:
                bag.write(name, PAYLOAD, time_ns, time_ns)
                time_ns += step_ns
        bag.flush()
    return start_ns + chunks * 1_000_000_000


def _index_records(path: Path) -> tuple[int, int]:
    """(chunks, bytes of their Chunk Index records) in a finished file's summary."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    total = 0
    for index in summary.chunk_indexes:
        builder = RecordBuilder()
        index.write(builder)
        total += len(builder.end())
    return len(summary.chunk_indexes), total


def _writer_bytes(snapshot: tracemalloc.Snapshot) -> int:
    """Traced bytes allocated by the bag writer's code: mcap and kite_ros.recording."""
    packages = [str(Path(mcap.__file__).parent), str(Path(kite_ros.recording.__file__).parent)]
    filters = [tracemalloc.Filter(True, f"{package}/*") for package in packages]
    return sum(stat.size for stat in snapshot.filter_traces(filters).statistics("filename"))


def _traced(action) -> int:
    """Growth of the writer's traced bytes over ``action()``."""
    gc.collect()
    before = _writer_bytes(tracemalloc.take_snapshot())
    action()
    gc.collect()
    return _writer_bytes(tracemalloc.take_snapshot()) - before


def test_one_file_keeps_the_chunk_index_as_the_format_stores_it(tmp_path):
    bag = _open(tmp_path / "one")
    _write_chunks(bag, 40, 10**18)
    held = bag.index_bytes
    assert bag.chunk_count == 40
    bag.close()
    chunks, stored = _index_records(bag.storage_path)
    assert chunks == 40
    assert held == stored  # exactly the summary's records, nothing else per chunk
    assert stored == 40 * (73 + 10 * len(TOPICS) + len("zstd"))


def test_split_holds_only_the_current_files_index_and_releases_the_last_writer(tmp_path):
    bag = _open(tmp_path / "split", max_bag_duration_ns=10 * 1_000_000_000)
    time_ns = _write_chunks(bag, 10, 10**18)
    first = weakref.ref(bag._storage)
    time_ns = _write_chunks(bag, 3, time_ns)  # the first message of these splits
    gc.collect()
    assert first() is None, gc.get_referrers(first())  # the finished file's writer is gone
    assert len(bag.storage_paths) == 2
    assert bag.chunk_count == 3
    assert bag.index_bytes == 3 * (73 + 10 * len(TOPICS) + len("zstd"))
    bag.close()
    assert _index_records(bag.storage_paths[0])[0] == 10


def test_writer_memory_grows_by_the_index_alone(tmp_path):
    """tracemalloc, in a bag of one file and in a split one, over 60 chunks (60 s)."""
    record = 73 + 10 * len(TOPICS) + len("zstd")
    tracemalloc.start()
    try:
        one = _open(tmp_path / "one")
        time_ns = _write_chunks(one, 10, 10**18)  # caches, buffers and pools warm up first
        one_growth = _traced(lambda: _write_chunks(one, 60, time_ns))
        one.close()
        split = _open(tmp_path / "split", max_bag_duration_ns=10 * 1_000_000_000)
        time_ns = _write_chunks(split, 15, 10**18)
        split_growth = _traced(lambda: _write_chunks(split, 60, time_ns))
        files = len(split.storage_paths)
        split.close()
    finally:
        tracemalloc.stop()
    # mcap's own list of ChunkIndex objects took ~1 kB a chunk (+60 kB here); the bytes of the
    # records are 177, and a bytearray over-allocates by up to 1/8.
    assert one_growth <= 60 * record * 1.2 + 2048, one_growth
    # Six more files: each an entry of the metadata (its name, times, count), no index kept;
    # both ends of the span are 5 chunks into a file.
    assert files == 8
    assert split_growth <= 6 * 512 + 2048, split_growth


def test_the_recorders_trim_hands_the_heaps_free_pages_back():
    """Blocks freed between live ones stay resident until ``release_free_heap`` (glibc's
    ``malloc_trim(0)``) returns their pages: 40 MB of 1 kB blocks, 63 of each 64 freed."""
    from kite_ros.nodes.recorder import _malloc_trim, release_free_heap

    if _malloc_trim() is None:
        pytest.skip("this C library has no malloc_trim")

    def rss_kb() -> int:
        status = Path("/proc/self/status").read_text().splitlines()
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))

    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
    blocks = [libc.malloc(1024) for _ in range(40_000)]
    for block in blocks:
        libc.memset(block, 1, 1024)  # touched: resident
    for i, block in enumerate(blocks):
        if i % 64:
            libc.free(block)
    before = rss_kb()
    release_free_heap()
    assert before - rss_kb() > 20_000  # most of the 39 MB freed (measured: 37 MB back)
    for block in blocks[::64]:
        libc.free(block)
