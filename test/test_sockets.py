"""Loopback means loopback: every socket a node listens on is bound to 127.0.0.1 (or ::1).

Each node runs as its own process with the suite's environment (``kite_ros.ros_env``); its
sockets are the ``socket:[inode]`` links in ``/proc/<pid>/fd``, and their local addresses come
from ``/proc/net/{udp,udp6,tcp,tcp6}``. Shared memory (``/dev/shm``) and Unix sockets carry
nothing off the host and are not listed. The probe in the test process is checked too.

The one exception is the price of the project's isolation rule,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (which keeps discovery on this host even where the
profile is missing or broken): with it rmw_fastrtps adds a UDPv4 transport of its own beside the
profile's, without the profile's interface whitelist, and that transport's output sockets are
bound to 0.0.0.0 and to each host address (measured: one each, on ephemeral ports). They only
send, and the participant announces no locator on them, so nothing is received there; the test
bounds them to that: UDP, at most one on 0.0.0.0 plus one per host address, none on a port of
the domain's RTPS range (where a participant listens: 7400 + 250·domain onwards, the discovery
multicast of a profile that fell back to Fast DDS's defaults included). With
``SYSTEM_DEFAULT`` and this profile they are gone (README, "Sockets"), but the project keeps the
rule.
"""

from __future__ import annotations

import ipaddress
import itertools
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


def rtps_ports(domain_id: int) -> range:
    """The UDP ports a Fast DDS participant of ``domain_id`` listens on (RTPS port mapping)."""
    return range(7400 + 250 * domain_id, 7400 + 250 * (domain_id + 1))


def host_addresses() -> set[str]:
    """This host's IPv4 addresses other than loopback, from the kernel's routing table."""
    lines = Path("/proc/net/fib_trie").read_text().splitlines()
    found = set()
    for before, line in itertools.pairwise(lines):
        if "/32 host LOCAL" in line:
            address = before.split()[-1]
            if not ipaddress.ip_address(address).is_loopback:
                found.add(address)
    return found


def unexplained(found: list[tuple[str, str, int]], domain_id: int,
                hosts: set[str]) -> list[tuple[str, str, int]]:
    """The sockets off loopback that are not rmw's LOCALHOST output sockets (see above)."""
    off = off_loopback(found)
    outputs = [s for s in off if s[0] == "udp" and s[2] not in rtps_ports(domain_id)
               and (s[1] == "0.0.0.0" or s[1] in hosts)]
    per_address = {address: sum(1 for s in outputs if s[1] == address)
                   for address in {s[1] for s in outputs}}
    if any(count > 1 for count in per_address.values()):
        return off
    return [s for s in off if s not in outputs]


def test_address_decoding():
    assert _address("0100007F") == "127.0.0.1"
    assert _address("00000000") == "0.0.0.0"
    assert _address("00000000000000000000000001000000") == "::1"
    assert off_loopback([("udp", "127.0.0.1", 1), ("udp", "0.0.0.0", 2),
                         ("udp6", "::1", 3), ("udp", "192.0.2.2", 4)]) == \
        [("udp", "0.0.0.0", 2), ("udp", "192.0.2.2", 4)]


def test_only_rmws_output_sockets_are_excused():
    hosts = {"192.0.2.2"}
    outputs = [("udp", "127.0.0.1", 7410), ("udp", "0.0.0.0", 44908), ("udp", "192.0.2.2", 41719)]
    assert unexplained(outputs, 0, hosts) == []
    # a participant listening off loopback: the domain's discovery multicast port, a TCP socket,
    # another host's address, or a second socket on one address
    assert unexplained([("udp", "0.0.0.0", 7400)], 0, hosts) == [("udp", "0.0.0.0", 7400)]
    assert unexplained([("udp", "0.0.0.0", 7650)], 1, hosts) == [("udp", "0.0.0.0", 7650)]
    assert unexplained([("tcp", "0.0.0.0", 8765)], 0, hosts) == [("tcp", "0.0.0.0", 8765)]
    assert unexplained([("udp", "198.51.100.7", 5000)], 0, hosts) == [("udp", "198.51.100.7", 5000)]
    twice = [("udp", "0.0.0.0", 44908), ("udp", "0.0.0.0", 44910)]
    assert unexplained(twice, 0, hosts) == twice


def test_every_node_listens_on_loopback_only(launch, probe, tmp_path, ros_session):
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
    hosts = host_addresses()
    wrong = {name: unexplained(found, ros_session.domain_id, hosts)
             for name, found in bound.items()}
    wrong = {name: found for name, found in wrong.items() if found}
    assert not wrong, f"sockets bound off loopback: {wrong}"
    for process in nodes.values():
        assert process.stop() == 0, process.output()
