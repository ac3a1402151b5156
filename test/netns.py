"""Hosts made of Linux network namespaces, for the multi-host tests (root only).

- :class:`Network` creates a switch namespace holding a bridge and one namespace per host, each
  joined to the bridge by a veth pair created directly inside the namespaces: the root
  namespace gets no link and no address, and no namespace has a route, so nothing leaves them.
- Addresses are in :data:`SUBNET` (10.231.77.0/29), used nowhere on this machine (checked
  when the network is made).
- Every namespace is called ``kite-<tag>-<host>``; :meth:`Network.close` ends the processes
  still inside them (our own: nothing else runs there) and deletes the namespaces, which takes
  their links with them. Use it as a context manager, so that happens when a test fails too.
- :func:`require` skips a test that cannot run here (not root, no ``ip netns``), and fails it
  under ``CI=true``, where it must run.
- :func:`multihost_profile` fills ``config/fastdds-multihost.xml`` for one host.
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import shutil
import signal
import subprocess
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from kite_ros import keystore
from kite_ros.ros_env import config_dir

PREFIX = "kite-"
SUBNET = ipaddress.ip_network("10.231.77.0/29")
IFACE = "kite0"
ETC_NETNS = Path("/etc/netns")
"""``ip netns exec NS`` bind-mounts ``/etc/netns/NS/*`` over ``/etc`` for the program it runs."""


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS``; raise with its stderr when ``check`` and it fails."""
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10,
                            check=False)
    if check and result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip()}")
    return result


def unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    probe = f"{PREFIX}probe-{os.getpid()}"
    made = ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


def require() -> None:
    """Skip (fail under CI=true) when network namespaces are unavailable."""
    reason = unavailable()
    if reason is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI must run the netns tests: {reason}")
    pytest.skip(reason)


def namespaces() -> list[str]:
    """Names of the network namespaces that exist now."""
    out = ip("netns", "list").stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def used_addresses() -> list[ipaddress.IPv4Interface]:
    """IPv4 addresses on the root namespace's links."""
    out = ip("-4", "-o", "addr", "show").stdout
    return [ipaddress.ip_interface(line.split()[3]) for line in out.splitlines()]


@dataclass(frozen=True)
class Host:
    """One namespace of a :class:`Network`: its name and its address on the bridge."""

    netns: str
    address: str

    def command(self, argv: Sequence[str | Path]) -> list[str]:
        """``argv`` run inside this host (``ip netns exec`` execs it: the pid is the program's)."""
        return ["ip", "netns", "exec", self.netns, *(str(a) for a in argv)]


class Network:
    """Hosts on one bridge; ``with Network("t", ["a", "b"]) as net: net.hosts["a"]``."""

    def __init__(self, tag: str, names: Sequence[str]) -> None:
        self.switch = f"{PREFIX}{tag}-sw"
        addresses = list(SUBNET.hosts())
        if len(names) > len(addresses):
            raise ValueError(f"{SUBNET} has room for {len(addresses)} hosts")
        self.hosts = {name: Host(f"{PREFIX}{tag}-{name}", str(address))
                      for name, address in zip(names, addresses, strict=False)}
        self._made: list[str] = []

    def __enter__(self) -> Network:
        clash = [a for a in used_addresses() if a.network.overlaps(SUBNET)]
        if clash:
            raise RuntimeError(f"{SUBNET} is in use on this machine: {clash}")
        try:
            self._make()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _make(self) -> None:
        for netns in [self.switch, *(h.netns for h in self.hosts.values())]:
            ip("netns", "add", netns)
            self._made.append(netns)
            ip("-n", netns, "link", "set", "lo", "up")
        ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        ip("-n", self.switch, "link", "set", "br0", "up")
        for index, host in enumerate(self.hosts.values()):
            # Fast DDS derives its host id from /etc/machine-id: with the machine's own, it
            # takes the other namespaces for its own host and never reaches their addresses.
            etc = ETC_NETNS / host.netns
            etc.mkdir(parents=True, exist_ok=True)
            (etc / "machine-id").write_text(uuid.uuid4().hex + "\n")
            port = f"port{index}"
            ip("-n", host.netns, "link", "add", IFACE, "type", "veth",
               "peer", "name", port, "netns", self.switch)
            ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            ip("-n", host.netns, "addr", "add", f"{host.address}/{SUBNET.prefixlen}",
               "dev", IFACE)
            ip("-n", host.netns, "link", "set", IFACE, "up")

    def link(self, host: str, up: bool) -> None:
        """Bring ``host``'s link to the bridge up or down (a partition of that host)."""
        ip("-n", self.hosts[host].netns, "link", "set", IFACE, "up" if up else "down")

    def close(self) -> None:
        """End the processes left in our namespaces, by pid, then delete the namespaces."""
        for netns in reversed(self._made):
            pids = [int(p) for p in ip("netns", "pids", netns, check=False).stdout.split()]
            for sig in (signal.SIGTERM, signal.SIGKILL):
                for pid in pids:
                    try:
                        os.kill(pid, sig)
                    except ProcessLookupError:
                        pass
                deadline = time.monotonic() + 3.0
                while pids and time.monotonic() < deadline:
                    pids = [p for p in pids if Path(f"/proc/{p}").exists()]
                    time.sleep(0.05)
            ip("netns", "del", netns, check=False)
            shutil.rmtree(ETC_NETNS / netns, ignore_errors=True)
        self._made.clear()
        if ETC_NETNS.is_dir() and not any(ETC_NETNS.iterdir()):
            ETC_NETNS.rmdir()


def multihost_profile(host: Host, peers: Sequence[Host], path: Path) -> Path:
    """``config/fastdds-multihost.xml`` filled for ``host`` with ``peers``, written to ``path``."""
    template = (config_dir() / "fastdds-multihost.xml").read_text()
    locators = "\n            ".join(
        f"<locator><udpv4><address>{peer.address}</address></udpv4></locator>" for peer in peers)
    path.write_text(template.replace("@SELF@", host.address).replace("@PEERS@", locators))
    return path


def multihost_env(profile: Path) -> dict[str, str]:
    """The variables a node on a host of the suite runs with (README, "Many hosts")."""
    return {"FASTDDS_DEFAULT_PROFILES_FILE": str(profile),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"}


WATCHER = """
import sys, time, rclpy
from rclpy.executors import ExternalShutdownException
from rosgraph_msgs.msg import Clock
from kite_ros.nodes.common import topic_qos
rclpy.init()
node = rclpy.create_node("kite_netns_watcher")
last = [None]
def on_clock(message):
    last[0] = message.clock.sec * 1_000_000_000 + message.clock.nanosec
node.create_subscription(Clock, "/clock", on_clock, topic_qos(clock=True))
printed = None
try:
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.1)
        if last[0] != printed:
            print(f"clock {last[0]}", flush=True)
            printed = last[0]
except (KeyboardInterrupt, ExternalShutdownException):  # rclpy's handler races Python's
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""
"""A node that prints ``clock <ns>`` when ``/clock`` moves: the tests' eyes inside a host."""

SEQUENCE = """
import sys, time, rclpy
from std_msgs.msg import Int64
from kite_ros.nodes.common import topic_qos
count, rate_hz = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("kite_netns_sequence")
publisher = node.create_publisher(Int64, "/sequence", topic_qos())
while publisher.get_subscription_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.05)
print("matched", flush=True)
for number in range(count):
    publisher.publish(Int64(data=number))
    time.sleep(1.0 / rate_hz)
time.sleep(2.0)  # time for the last repairs before the writer goes
print("sent", count, flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""
"""Publishes ``/sequence`` 0..N-1 (argv: N, rate) with the suite's QoS once a reader matched."""

SNIFFER = """
import json, socket, sys, time
needle, seconds = sys.argv[1].encode(), float(sys.argv[2])
sniffer = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(0x0800))
sniffer.settimeout(0.2)
counts = {"tcp": 0, "udp": 0, "tcp_with_needle": 0, "udp_with_needle": 0}
end = time.monotonic() + seconds
print("sniffing", flush=True)
while time.monotonic() < end:
    try:
        frame = sniffer.recv(65535)
    except TimeoutError:
        continue
    protocol = {6: "tcp", 17: "udp"}.get(frame[14 + 9])
    if protocol:
        counts[protocol] += 1
        counts[protocol + "_with_needle"] += needle in frame
print("sniffed " + json.dumps(counts), flush=True)
"""
"""Counts the IPv4 TCP and UDP packets on the host's links for argv[2] s, and those whose
bytes contain argv[1] (a topic name: in clear on UDP, never under TLS)."""


def sniffed(output: str) -> dict[str, int]:
    """The counts the :data:`SNIFFER` printed."""
    match = re.search(r"sniffed (\{.*\})", output)
    if match is None:
        raise AssertionError(f"the sniffer printed no counts:\n{output}")
    return dict(json.loads(match.group(1)))


def last_clock_ns(output: str) -> int:
    """The latest ``/clock`` the :data:`WATCHER` printed, or -1."""
    values = [int(line.split()[1]) for line in output.splitlines() if line.startswith("clock ")]
    return values[-1] if values else -1


def nft_available() -> str | None:
    """Why packets cannot be dropped here (no ``nft``), or None."""
    if shutil.which("nft"):
        return None
    return "nftables' nft is not installed (apt-get install nftables)"


def drop_share(host: Host, percent: int) -> None:
    """Drop ``percent`` % of the UDP packets ``host`` receives on its link, at random (nftables).

    ``tc netem`` is not in this kernel; nftables' ``numgen random`` is. Dropped on input, so
    the sender sees a lost packet, not an error (an output rule fails its ``sendto`` with
    EPERM). The table lives in the host's namespace and goes with it.
    """
    rule = (f"table inet kite_loss {{\n chain in {{\n  type filter hook input priority 0;\n"
            f"  iifname {IFACE} meta l4proto udp numgen random mod 100 < {percent} counter drop\n"
            " }\n}\n")
    subprocess.run(["ip", "netns", "exec", host.netns, "nft", "-f", "-"], input=rule, text=True,
                   check=True, capture_output=True, timeout=10)


def dropped(host: Host) -> int:
    """Packets the :func:`drop_share` rule of ``host`` has dropped so far."""
    out = subprocess.run(["ip", "netns", "exec", host.netns, "nft", "list", "table", "inet",
                          "kite_loss"], capture_output=True, text=True, check=True,
                         timeout=10).stdout
    return sum(int(n) for n in re.findall(r"counter packets (\d+)", out))


@dataclass(frozen=True)
class Endpoint:
    """One node of the secure mode: its host and its own TCP listening port."""

    host: Host
    port: int

    @property
    def tcp(self) -> keystore.Endpoint:
        """Where it listens, as ``kite-keystore profile`` takes it."""
        return keystore.Endpoint(self.host.address, self.port)


def run_tag() -> str:
    """The tag of this test process's networks: other runs' namespaces never carry it."""
    return f"{os.getpid() % 100000}"


def leftovers() -> list[str]:
    """This process's ``kite-`` namespaces and ``/etc/netns`` folders that exist now (none
    after a run; another run's, in parallel, are not ours to judge)."""
    mine = f"{PREFIX}{run_tag()}-"
    found = [n for n in namespaces() if n.startswith(mine)]
    if ETC_NETNS.is_dir():
        found += [str(p) for p in ETC_NETNS.glob(f"{mine}*")]
    return found
