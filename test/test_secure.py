"""The secure mode keeps intruders out; SROS2 does not, on these wheels.

- Hosts ``a`` (simulator, recorder) and ``b`` (controller, wind) run the suite over Fast DDS TCP
  with mutual TLS (``config/fastdds-secure.xml``), with certificates from ``kite-keystore``.
- Host ``c`` runs an intruder: an rclpy node on the same domain that publishes
  ``bridle_angle_cmd`` and ``altitude_setpoint`` (NaN, which the simulator and the controller
  log and drop: each log line is a message that reached them, so the logs count them). Without
  a certificate (plain TCP) or with one from another CA it discovers nothing and nothing
  reaches the nodes; the same intruder with a certificate from the suite's CA gets through,
  which shows the test can tell the two apart.
- ``kite-keystore`` itself: the chain, the names, and its refusals.
- ``ROS_SECURITY_ENABLE=true`` with ``ROS_SECURITY_STRATEGY=Enforce``: the wheels' Fast DDS has
  no DDS-Security plugins, so a node refuses to start; the test holds what it prints.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import harness
import netns
import pytest

from kite_ros import keystore

STARTUP_S = 30.0
INTRUDE_S = 8.0
SNIFF_S = 20.0

INTRUDER = """
import json, math, sys, time, rclpy
from std_msgs.msg import Float64
from kite_ros.nodes.common import topic_qos
rclpy.init()
node = rclpy.create_node("intruder")
commands = node.create_publisher(Float64, "/bridle_angle_cmd", topic_qos())
setpoints = node.create_publisher(Float64, "/altitude_setpoint", topic_qos(latched=True))
end = time.monotonic() + float(sys.argv[1])
sent, seen, matched = 0, set(), {"bridle_angle_cmd": 0, "altitude_setpoint": 0}
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
    commands.publish(Float64(data=math.nan))
    setpoints.publish(Float64(data=math.nan))
    sent += 1
    seen |= set(node.get_node_names())
    matched = {"bridle_angle_cmd": max(matched["bridle_angle_cmd"],
                                       commands.get_subscription_count()),
               "altitude_setpoint": max(matched["altitude_setpoint"],
                                        setpoints.get_subscription_count())}
print("intruder " + json.dumps({"sent": sent, "nodes": sorted(seen), "matched": matched}),
      flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""
"""Publishes NaN commands and setpoints for argv[1] s; prints what it saw of the graph."""


@dataclass
class SecureSuite:
    """Network, keystore and the endpoints (host and TCP port) of each node."""

    net: netns.Network
    keys: Path
    endpoints: dict[str, netns.Endpoint]
    tmp: Path

    def env(self, node: str, identity: str | None, keys: Path | None = None) -> dict[str, str]:
        """The secure environment of ``node`` with ``identity``'s key and CA from ``keys``
        (default: the suite's keystore); identity None: TCP without TLS."""
        endpoint = self.endpoints[node].tcp
        keys = keys or self.keys
        members = [e.tcp for name, e in self.endpoints.items() if not name.startswith("intruder")]
        if not node.startswith("intruder"):
            assert identity is not None
            text = keystore.secure_profile(keys, identity, endpoint, members)
        else:
            # An intruder knows where the suite listens and dials every node of it; the suite
            # knows nothing of it, so never dials it and no pair dials both ways (when it did,
            # every node of the suite died of a segmentation fault in Fast DDS: README,
            # "Secure mode").
            key, cert = keystore.host_files(keys, identity or "c")
            text = keystore.fill_profile(endpoint, members, keys / keystore.CA_CERT, cert, key)
            if identity is None:
                # No <tls> element at all: a plain TCP participant.
                text = re.sub(r"\s*<tls>.*</tls>", "", text, flags=re.S)
        path = self.tmp / f"fastdds-{node}.xml"
        path.write_text(text)
        return {"FASTDDS_DEFAULT_PROFILES_FILE": str(path),
                "ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"}

    def start(self, launch: harness.Launcher, node: str, identity: str | None,
              command: list[str] | None = None, **kwargs: object) -> harness.NodeProcess:
        host = self.endpoints[node].host
        program = command or [str(harness.BIN / f"kite-{node}")]
        return launch(node, executable=host.command(program), env=self.env(node, identity),
                      **kwargs)  # type: ignore[arg-type]


PORTS = {"recorder": ("a", 7410), "simulator": ("a", 7411), "controller": ("b", 7420),
         "wind": ("b", 7421), "intruder": ("c", 7430)}


@pytest.fixture
def suite(tmp_path: Path) -> Iterator[SecureSuite]:
    netns.require()
    keys = tmp_path / "keys"
    keystore.make_ca(keys)
    with netns.Network(netns.run_tag(), ["a", "b", "c"]) as net:
        for name, host in net.hosts.items():
            keystore.issue(keys, name, [host.address])
        # Another CA's identity for host c: a certificate, but not one the suite trusts.
        keystore.make_ca(keys / "rogue")
        keystore.issue(keys / "rogue", "c", [net.hosts["c"].address])
        endpoints = {node: netns.Endpoint(net.hosts[host], port)
                     for node, (host, port) in PORTS.items()}
        yield SecureSuite(net, keys, endpoints, tmp_path)


def intrude(suite: SecureSuite, launch: harness.Launcher, identity: str | None,
            keys: Path | None = None) -> dict[str, object]:
    """Run the intruder on c with ``identity`` from ``keys`` for INTRUDE_S; what it reported."""
    command = [sys.executable, "-c", INTRUDER, str(INTRUDE_S)]
    node = launch("intruder", executable=suite.endpoints["intruder"].host.command(command),
                  env=suite.env("intruder", identity, keys))
    match = node.wait_for_output(r"intruder (\{.*\})", timeout=INTRUDE_S + STARTUP_S)
    # Its exit is not the point (a participant with refused TLS peers can be slow to go).
    node.stop()
    return json.loads(match.group(1))


def reached(node: harness.NodeProcess, topic: str) -> int:
    """Messages on ``topic`` the node logged as dropped (NaN): the intruder's that reached it."""
    count = 0
    for line in node.output().splitlines():
        if f"dropped a message on {topic}:" in line:
            more = re.search(r"\((\d+) more refused", line)
            count += 1 + (int(more.group(1)) if more else 0)
    return count


# One rerun: in one full CI run of 620 tests the recorder did not see the simulator's
# /joint_states on its own host within 30 s of TLS discovery (b's commands it had); alone the test
# passed 4 of 4 runs in 36 s. The rerun starts a new suite, so what it proves is unchanged: an
# intruder never gets through, a valid one does.
@pytest.mark.flaky(reruns=1, reruns_delay=2)
@pytest.mark.ros
@pytest.mark.netns
def test_an_intruder_without_the_suites_certificate_reaches_nothing(suite, launch, tmp_path):
    bag = tmp_path / "bag"
    # Host a's links from before discovery on: the topic names go by in every discovery.
    sniffer = launch("sniffer", executable=suite.endpoints["recorder"].host.command(
        [sys.executable, "-c", netns.SNIFFER, "bridle_angle_cmd", str(SNIFF_S)]))
    sniffer.wait_for_output("sniffing", timeout=STARTUP_S)
    nodes = {
        "recorder": suite.start(launch, "recorder", "a", params={
            "output": str(bag), "topics": ["/joint_states", "/bridle_angle_cmd"],
            "discovery_period_s": 0.05}),
        "simulator": suite.start(launch, "simulator", "a", params={"publish_rate_hz": 20.0}),
        "controller": suite.start(launch, "controller", "b", params={"rate_hz": 20.0}),
        "wind": suite.start(launch, "wind", "b", params={"rate_hz": 20.0})}

    def logs() -> str:
        return "\n".join(f"--- {n}\n{p.output()[-2000:]}" for n, p in nodes.items())

    # The suite itself talks over TLS: a's recorder records b's commands.
    for topic in ("/joint_states", "/bridle_angle_cmd"):
        try:
            nodes["recorder"].wait_for_output(rf"recording {re.escape(topic)} \[", STARTUP_S)
        except AssertionError as error:
            raise AssertionError(f"{error}\n{logs()}") from None
    nodes["controller"].wait_for_output("law open_loop", STARTUP_S)
    # Each node on its profile: a profile Fast DDS cannot parse leaves the node on UDP in the
    # clear, one whose TLS files do not load on plain TCP.
    for name, process in nodes.items():
        for line in ("XMLPARSER", "Error configuring TLS", "without security"):
            assert line not in process.output(), f"{name}: {line}\n{logs()}"

    outsiders = {"no certificate": intrude(suite, launch, None),
                 "another CA's certificate": intrude(suite, launch, "c", suite.keys / "rogue")}
    outcome = {what: (report, reached(nodes["simulator"], "bridle_angle_cmd"),
                      reached(nodes["controller"], "altitude_setpoint"))
               for what, report in outsiders.items()}
    insider = intrude(suite, launch, "c")
    time.sleep(1.0)
    got_in = (reached(nodes["simulator"], "bridle_angle_cmd"),
              reached(nodes["controller"], "altitude_setpoint"))
    for what, (report, commands, setpoints) in outcome.items():
        print(f"\nintruder with {what}: saw nodes {report['nodes']}, matched {report['matched']}"
              f", sent {report['sent']}; reached the simulator {commands}, the controller "
              f"{setpoints}")
    print(f"intruder with the suite's certificate: saw {insider['nodes']}, matched "
          f"{insider['matched']}; reached the simulator {got_in[0]}, the controller {got_in[1]}")
    counts = netns.sniffed(sniffer.wait_for_output(r"sniffed", timeout=SNIFF_S).string)
    print(f"host a's links over the first {SNIFF_S:g} s: {counts}")
    # Encrypted: TCP all along (the suite, the intruders), never the topic name in clear (on
    # UDP test_multihost's sniffer finds it).
    assert counts["tcp"] > 100 and counts["udp"] == 0 and counts["tcp_with_needle"] == 0
    for what, (report, commands, setpoints) in outcome.items():
        assert report["nodes"] == ["intruder"], f"{what}: discovered the suite\n{logs()}"
        assert report["matched"] == {"bridle_angle_cmd": 0, "altitude_setpoint": 0}, what
        assert (commands, setpoints) == (0, 0), f"{what}: got through\n{logs()}"
    assert {"simulator", "controller"} <= set(insider["nodes"]), logs()
    assert got_in[0] > 0 and got_in[1] > 0, logs()
    codes = {name: node.stop() for name, node in reversed(nodes.items())}
    assert codes == dict.fromkeys(codes, 0), logs()


@pytest.mark.ros
def test_sros2_enforce_refuses_to_start_without_security_plugins(tmp_path, ros_session):
    """SROS2 on these wheels: a node with security enforced exits at start-up.

    rmw_fastrtps reads the keystore path and then finds its Fast DDS built without
    DDS-Security; the keystore's contents never matter (an empty ``enclaves`` here).
    """
    env = ros_session.env({"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
                           "ROS_SECURITY_KEYSTORE": str(tmp_path / "sros2_keystore")})
    (tmp_path / "sros2_keystore" / "enclaves").mkdir(parents=True)
    result = subprocess.run([str(harness.BIN / "kite-wind")], env=env, capture_output=True,
                            text=True, timeout=60)
    output = result.stdout + result.stderr
    print(f"\nexit {result.returncode}:\n{output[-1500:]}")
    assert result.returncode != 0
    assert "This Fast DDS version doesn't have the security libraries" in output
    assert "publishing" not in output  # it never got as far as its first publisher


def test_kite_keystore_issues_host_certificates_that_chain_to_its_ca(tmp_path, capsys):
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature

    keys = tmp_path / "keys"
    assert keystore.main(["init", str(keys)]) == 0
    assert keystore.main(["issue", str(keys), "kite-a", "--ip", "10.0.0.1"]) == 0
    ca = x509.load_pem_x509_certificate((keys / keystore.CA_CERT).read_bytes())
    key_path, cert_path = keystore.host_files(keys, "kite-a")
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    cert.verify_directly_issued_by(ca)  # raises if the CA did not sign it
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert names.get_values_for_type(x509.DNSName) == ["kite-a"]
    assert [str(a) for a in names.get_values_for_type(x509.IPAddress)] == ["10.0.0.1"]
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert (keys / keystore.CA_KEY).stat().st_mode & 0o777 == 0o600
    assert key_path.stat().st_mode & 0o777 == 0o600
    # Another CA's host is not the first CA's.
    keystore.make_ca(tmp_path / "other")
    _, other = keystore.issue(tmp_path / "other", "kite-a")
    with pytest.raises(InvalidSignature):
        x509.load_pem_x509_certificate(other.read_bytes()).verify_directly_issued_by(ca)
    capsys.readouterr()


def test_kite_keystore_profile_dials_each_pair_from_one_end(tmp_path, capsys):
    """Four nodes on two hosts: each lists as initial peers only the nodes with a higher port
    (on equal ports a higher address), so of every pair one end dials; the last node lists
    none, and no empty list either (Fast DDS refuses the whole profile over one)."""
    from xml.etree import ElementTree

    keys = tmp_path / "keys"
    keystore.make_ca(keys)
    keystore.issue(keys, "a", ["10.0.0.1"])
    keystore.issue(keys, "b", ["10.0.0.2"])
    suite = ["10.0.0.1:7410", "10.0.0.1:7411", "10.0.0.2:7411", "10.0.0.2:7420"]
    ns = {"d": "http://www.eprosima.com"}
    dialled = {}
    for listen in suite:
        host = "a" if listen.startswith("10.0.0.1") else "b"
        argv = ["profile", str(keys), host, "--listen", listen]
        for peer in suite:
            argv += ["--peer", peer]
        assert keystore.main(argv) == 0
        root = ElementTree.fromstring(capsys.readouterr().out)
        locators = root.findall(".//d:initialPeersList/d:locator/d:tcpv4", ns)
        dialled[listen] = [f"{loc.findtext('d:address', namespaces=ns)}:"
                           f"{loc.findtext('d:physical_port', namespaces=ns)}" for loc in locators]
        address, port = listen.split(":")
        assert root.findtext(".//d:interfaceWhiteList/d:address", namespaces=ns) == address
        assert root.findtext(".//d:listening_ports/d:port", namespaces=ns) == port
        assert root.findtext(".//d:tls/d:private_key_file", namespaces=ns) == str(
            (keys / f"{host}.key.pem").resolve())
        assert "@" not in ElementTree.tostring(root, encoding="unicode")
    assert dialled == {"10.0.0.1:7410": suite[1:], "10.0.0.1:7411": suite[2:],
                       "10.0.0.2:7411": suite[3:], "10.0.0.2:7420": []}
    last = keystore.secure_profile(keys, "b", keystore.Endpoint("10.0.0.2", 7420),
                                   [keystore.Endpoint.parse(p) for p in suite])
    assert ElementTree.fromstring(last).find(".//d:initialPeersList", ns) is None
    pairs = [(x, y) for x in suite for y in suite if x < y]
    assert all((y in dialled[x]) != (x in dialled[y]) for x, y in pairs)


@pytest.mark.parametrize(("argv", "message"), [
    (["profile", "{keys}", "kite-a", "--listen", "10.0.0.1"], "is not ADDRESS:PORT"),
    (["profile", "{keys}", "kite-a", "--listen", "10.0.0.1:0"], "the port must be in 1..65535"),
    (["profile", "{keys}", "kite-z", "--listen", "10.0.0.1:7410"], "kite-z.key.pem does not"),
    (["profile", "{empty}", "kite-a", "--listen", "10.0.0.1:7410"], "ca.cert.pem does not"),
    (["init", "{keys}"], "exists already; not overwriting it"),
    (["issue", "{keys}", "kite-a"], "exists already; not overwriting it"),
    (["issue", "{empty}", "kite-b"], "no CA in"),
    (["issue", "{keys}", "../evil"], "host name '../evil'"),
    (["issue", "{keys}", "kite-c", "--ip", "10.0.0.300"], "10.0.0.300"),
    (["issue", "{keys}", "kite-d", "--days", "0"], "--days must be in 1..36500"),
])
def test_kite_keystore_refuses_with_one_line_and_exit_1(tmp_path, capsys, argv, message):
    keys = tmp_path / "keys"
    keystore.make_ca(keys)
    keystore.issue(keys, "kite-a")
    before = sorted(keys.iterdir())
    args = [a.format(keys=keys, empty=tmp_path / "empty") for a in argv]
    assert keystore.main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("kite-keystore: error: ") and message in err and err.count("\n") == 1
    assert sorted(keys.iterdir()) == before


@pytest.mark.netns
def test_no_kite_namespace_is_left_behind():
    """Runs last in this file: every namespace, link and folder the tests made is gone."""
    netns.require()
    assert netns.leftovers() == []
