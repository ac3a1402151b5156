"""Monte-Carlo ensembles on real Dask processes (issue 10), all on 127.0.0.1.

A LocalCluster in this process, and a `dask scheduler` with `dask worker` processes started
here: the rows equal the serial run's bit for bit, a worker killed mid-ensemble loses nothing,
and an unreachable scheduler or a worker of another version is one error line. Marked `dask`
(and `ros`, so that `-m "not ros"` stays the pure and fast selection): `pytest -m dask`.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from kite_ros.ensemble import EnsembleError, connect, load_spec, run
from kite_ros.ensemble.engine import local_cluster
from kite_ros.ensemble.report import write_rows
from kite_ros.simd import c_compiler

pytestmark = [pytest.mark.dask, pytest.mark.ros]

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "config" / "ensemble_smoke.yaml"
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def spec():
    return load_spec(SMOKE)


@pytest.fixture(scope="module")
def serial(spec):
    return run(spec, serial=True)


def _same_rows(a: list[dict], b: list[dict]) -> bool:
    # repr: bit-for-bit floats, and NaN equal to NaN.
    return repr(a) == repr(b)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Processes:
    """Processes started by a test, stopped by pid at its end."""

    def __init__(self, log_dir: Path) -> None:
        self.started: list[subprocess.Popen] = []
        self.logs: list = []
        self.log_dir = log_dir

    def start(self, args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        log = (self.log_dir / f"process{len(self.started)}.log").open("w")
        self.logs.append(log)
        process = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT,
                                   env={**os.environ, **(env or {})})
        self.started.append(process)
        return process

    def scheduler(self) -> str:
        port = _free_port()
        self.start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                    "--no-dashboard", "--dashboard-address", "127.0.0.1:0"])
        address = f"tcp://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    return address
            time.sleep(0.2)
        raise AssertionError(f"the scheduler did not listen on {address}")

    def worker(self, address: str, nanny: bool = True,
               env: dict[str, str] | None = None) -> subprocess.Popen:
        return self.start([str(BIN / "dask"), "worker", address, "--host", "127.0.0.1",
                           "--nthreads", "1", "--no-dashboard",
                           # its HTTP routes would listen on every interface otherwise
                           "--dashboard-address", "127.0.0.1:0",
                           "--nanny" if nanny else "--no-nanny"], env)

    def stop(self) -> None:
        for process in reversed(self.started):
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in self.started:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for log in self.logs:
            log.close()


@pytest.fixture
def processes(tmp_path):
    started = Processes(tmp_path)
    yield started
    started.stop()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers (without nannies: a worker killed stays dead)."""
    started = Processes(tmp_path_factory.mktemp("cluster"))
    try:
        address = started.scheduler()
        workers = [started.worker(address, nanny=False) for _ in range(2)]
        _wait_for_workers(address, 2)
        yield address, workers
    finally:
        started.stop()


def test_local_cluster_rows_equal_serial(spec, serial):
    result = run(spec, workers=2)
    assert result.workers == 2
    assert _same_rows(result.rows, serial.rows)


def test_remote_scheduler_rows_equal_serial(spec, serial, cluster, tmp_path):
    address, _ = cluster
    done = subprocess.run([str(BIN / "kite-analyze"), "ensemble", "--spec", str(SMOKE),
                           "--out", str(tmp_path / "remote"), "--scheduler", address,
                           "--quiet"], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert "2 Dask worker(s)" in (tmp_path / "remote" / f"{spec.name}_summary.txt").read_text()
    write_rows(serial, tmp_path / "serial")
    name = f"{spec.name}_rows.csv"
    assert (tmp_path / "remote" / name).read_text() == (tmp_path / "serial" / name).read_text()


def test_a_killed_worker_loses_no_run(spec, serial, cluster):
    address, workers = cluster
    client = connect(address)
    outcome: dict = {}
    try:
        pids = client.run(os.getpid)

        def fly() -> None:
            try:
                outcome["result"] = run(spec, client)
            except Exception as error:  # reported by the assertion below
                outcome["error"] = error

        flying = threading.Thread(target=fly)
        flying.start()
        victim = None
        deadline = time.monotonic() + 60
        while victim is None and time.monotonic() < deadline:
            busy = [a for a, keys in client.processing().items() if keys]
            victim = busy[0] if busy else None
            time.sleep(0.02)
        assert victim is not None and flying.is_alive()
        os.kill(pids[victim], signal.SIGKILL)
        flying.join(timeout=180)
        assert not flying.is_alive()
        assert "error" not in outcome, outcome.get("error")
        assert sum(w.poll() is not None for w in workers) == 1  # one worker died mid-ensemble
        assert outcome["result"].workers == 1
    finally:
        client.close()
    assert _same_rows(outcome["result"].rows, serial.rows)


def _wait_for_workers(address: str, count: int) -> None:
    from distributed import Client

    with Client(address, timeout=30, set_as_default=False) as client:
        client.wait_for_workers(count, timeout=120)


def _one_line_failure(args: list[str]) -> str:
    done = subprocess.run([str(BIN / "kite-analyze"), "ensemble", "--spec", str(SMOKE),
                           "--quiet", *args], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


def test_unreachable_scheduler_is_one_line(tmp_path):
    port = _free_port()
    line = _one_line_failure(["--out", str(tmp_path), "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}" in line


def test_worker_of_another_version_is_one_line(processes, tmp_path):
    # A worker whose environment has another kite_ros installed: its metadata comes first.
    site = tmp_path / "other"
    info = site / "kite_ros-9.9.9.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: kite_ros\nVersion: 9.9.9\n")
    address = processes.scheduler()
    processes.worker(address, env={"PYTHONPATH": str(site)})
    _wait_for_workers(address, 1)
    line = _one_line_failure(["--out", str(tmp_path / "out"), "--scheduler", address])
    assert "has kite_ros 9.9.9, this client 0.1.0" in line


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler here")
def test_a_worker_that_cannot_fly_the_kernel_is_refused_before_any_task(spec):
    """Workers without a C compiler, asked for simd: one error naming the worker, no rows."""
    with local_cluster(1) as client:
        # A lambda, pickled by value: it sets the worker's environment, not a copy of ours.
        client.run(lambda: os.environ.__setitem__("CC", "/nonexistent/cc"))
        assert set(client.run(lambda: os.environ["CC"]).values()) == {"/nonexistent/cc"}
        with pytest.raises(EnsembleError, match="cannot fly the simd kernel as this client"):
            run(spec, client, kernel="simd")
        # The kernel it has still flies, and the rows are the serial run's bit for bit.
        assert _same_rows(run(spec, client, kernel="numba").rows,
                          run(spec, serial=True, kernel="numba").rows)
