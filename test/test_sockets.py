"""Loopback means loopback: every socket of every node is bound to 127.0.0.1 (or ::1).

Each node runs as its own process with the suite's environment (``kite_ros.ros_env``); its
sockets are the ``socket:[inode]`` links in ``/proc/<pid>/fd``, and their local addresses come
from ``/proc/net/{udp,udp6,tcp,tcp6}``. Shared memory (``/dev/shm``) and Unix sockets carry
nothing off the host and are not listed. The probe in the test process is checked too.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import struct
from pathlib import Path

import pytest
from std_msgs.msg import Float64

from kite_ros.recording import BagWriter

pytestmark = pytest.mark.ros

STARTUP_S = 30.0
TABLES = ("udp", "udp6", "tcp", "tcp6")


def _address(hex_address: str) -> str:
    """A ``/proc/net`` local address (hex, host byte order per 32-bit word) as text."""
    raw = bytes.fromhex(hex_address)
    words = struct.unpack(f"<{len(raw) // 4}I", raw)
    packed = struct.pack(f">{len(words)}I", *words)
    family = socket.AF_INET if len(packed) == 4 else socket.AF_INET6
    return socket.inet_ntop(family, packed)


def sockets_of(pid: int) -> list[tuple[str, str, int]]:
    """(table, local address, port) of each IP socket the process has open."""
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed since the listing
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    found = []
    for table in TABLES:
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                address, port = fields[1].split(":")
                found.append((table, _address(address), int(port, 16)))
    return found


def off_loopback(found: list[tuple[str, str, int]]) -> list[tuple[str, str, int]]:
    return [s for s in found if not ipaddress.ip_address(s[1]).is_loopback]


def test_address_decoding():
    assert _address("0100007F") == "127.0.0.1"
    assert _address("00000000") == "0.0.0.0"
    assert _address("00000000000000000000000001000000") == "::1"
    assert off_loopback([("udp", "127.0.0.1", 1), ("udp", "0.0.0.0", 2),
                         ("udp6", "::1", 3), ("udp", "192.0.2.2", 4)]) == \
        [("udp", "0.0.0.0", 2), ("udp", "192.0.2.2", 4)]


def test_every_node_binds_loopback_only(launch, probe, tmp_path):
    bag = tmp_path / "play"
    with BagWriter(bag) as writer:
        writer.add_topic("/socket_check", "std_msgs/msg/Float64")
        writer.write("/socket_check", b"\x00\x01\x00\x00" + bytes(8), 1, 1)
    nodes = {
        "wind": launch("wind"),
        "simulator": launch("simulator"),
        "controller": launch("controller"),
        "recorder": launch("recorder", params={"output": str(tmp_path / "rec")}),
        "player": launch("player", params={"bag": str(bag), "loop": True,
                                           "wait_for_subscribers": 0}),
        "foxglove": launch("foxglove", params={"port": 0}),
    }
    # Discovery works on the loopback profile: the probe sees every node, and hears one.
    inbox = probe.subscribe("/socket_check", Float64)
    names = {"wind", "simulator", "controller", "recorder", "player", "foxglove"}
    assert probe.spin_until(
        lambda: names <= set(probe.node.get_node_names()), timeout=STARTUP_S), \
        (set(probe.node.get_node_names()), {n: p.output() for n, p in nodes.items()})
    assert probe.spin_until(lambda: len(inbox) > 0, timeout=STARTUP_S)
    probe.spin_for(1.0)  # every participant has opened its channels to the others

    bound = {name: sockets_of(process.pid) for name, process in nodes.items()}
    bound["probe (test process)"] = sockets_of(os.getpid())
    for name, found in bound.items():
        assert any(table == "udp" for table, _, _ in found), (name, found)  # it has some
    wrong = {name: off_loopback(found) for name, found in bound.items() if off_loopback(found)}
    assert not wrong, f"sockets bound off loopback: {wrong}"
    for process in nodes.values():
        assert process.stop() == 0, process.output()
