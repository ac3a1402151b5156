"""The suite on two hosts: network namespaces joined by a bridge, static-peer discovery over UDP.

Host ``a`` runs the simulator and the recorder, host ``b`` the wind and the controller (see
``test/netns.py``: no link or address outside the namespaces). Each host's nodes run with
``config/fastdds-multihost.xml`` filled for that host and ``ROS_AUTOMATIC_DISCOVERY_RANGE``
``SYSTEM_DEFAULT`` (README, "Many hosts"). The test process cannot see into the namespaces: the
recorder's bag and the logs are what it reads, and a watcher node inside host ``a`` reports
``/clock``.

- On the wall clock the open-loop law on ``b`` holds the altitude through a gust flown on ``a``.
- A lockstep run split over the hosts records the same states and commands, byte for byte, as
  the same run on one host with the loopback profile.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import harness
import netns
import numpy as np
import pytest

from kite_ros.bag_ros import decode_messages
from kite_ros.bringup import cpu_seconds
from kite_ros.control_loop import default_setpoint
from kite_ros.model import KiteParams
from kite_ros.recording import BagReader
from kite_ros.ros_env import config_dir
from kite_ros.scenario import NS, RATE_HZ, SIM_START_S, STOP_ORDER, ScenarioConfig, node_specs

pytestmark = [pytest.mark.ros, pytest.mark.netns]

KITE = KiteParams()
STARTUP_S = 30.0


@dataclass
class Hosts:
    """A :class:`netns.Network` and the environment of the nodes on each of its hosts."""

    net: netns.Network
    env: dict[str, dict[str, str]]

    def start(self, launch: harness.Launcher, host: str | None, node: str,
              command: Sequence[str | Path] | None = None, **kwargs: Any) -> harness.NodeProcess:
        """Start ``kite-<node>`` (or ``command``) on ``host``; None: this host, loopback."""
        program = [str(part) for part in (command or [harness.BIN / f"kite-{node}"])]
        if host is None:
            return launch(node, executable=program, **kwargs)
        return launch(node, executable=self.net.hosts[host].command(program),
                      env=self.env[host], **kwargs)


def make_hosts(tmp_path: Path, names: Sequence[str]) -> Iterator[Hosts]:
    """Namespaces ``names`` on one bridge, each with its filled multi-host profile."""
    netns.require()
    with netns.Network(netns.run_tag(), names) as net:
        peers = list(net.hosts.values())
        env = {name: netns.multihost_env(netns.multihost_profile(
            host, peers, tmp_path / f"fastdds-{name}.xml")) for name, host in net.hosts.items()}
        yield Hosts(net, env)


@pytest.fixture
def hosts(tmp_path: Path) -> Iterator[Hosts]:
    # Requested before ``launch``: the network goes after the launcher has stopped the nodes.
    yield from make_hosts(tmp_path, ["a", "b"])


def wait_recording(recorder: harness.NodeProcess, topics: Sequence[str]) -> None:
    for topic in topics:
        recorder.wait_for_output(rf"recording {re.escape(topic)} \[", timeout=STARTUP_S)


def stop(nodes: Mapping[str, harness.NodeProcess]) -> dict[str, int]:
    """Stop the nodes in the scenario's order (sources first, the recorder last)."""
    ordered = [n for group in STOP_ORDER for n in group]
    order = [n for n in ordered if n in nodes] + [n for n in nodes if n not in ordered]
    return {name: nodes[name].stop() for name in order}


def logs(nodes: Mapping[str, harness.NodeProcess]) -> str:
    return "\n".join(f"--- {name}\n{node.output()[-3000:]}" for name, node in nodes.items())


FLY_S = 20.0
SNIFF_S = 20.0
GUST_AT_S = 8.0  # s after the wind node's start; the lqr law needs a few s to start
# The lqr law with the bridle motor and the reel, as test_closed_loop_nodes flies it in lockstep.
MOTORS = {"delta_min_deg": 38.5, "delta_max_deg": 55.0, "r_min": 0.7, "r_max": 1.3}
WALL_TOPICS = ["/joint_states", "/bridle_angle_cmd", "/wind", "/flight_state"]

GUST_FILE = config_dir() / "wind_section6_gust.yaml"


def start_wall_clock_suite(hosts: Hosts, launch: harness.Launcher, bag: Path,
                           wind: Mapping[str, Any], topics: Sequence[str] = WALL_TOPICS,
                           ) -> dict[str, harness.NodeProcess]:
    """Recorder and simulator on a, controller (lqr) and then the wind (``wind``) on b."""
    nodes = {"recorder": hosts.start(launch, "a", "recorder", params={
        "output": str(bag), "topics": list(topics), "discovery_period_s": 0.05})}
    nodes["recorder"].wait_for_output("recording to", timeout=STARTUP_S)
    nodes["simulator"] = hosts.start(launch, "a", "simulator", params={
        "publish_rate_hz": 20.0, **MOTORS, "reel_enabled": True})
    nodes["controller"] = hosts.start(launch, "b", "controller", params={
        "rate_hz": 20.0, "law": "lqr", **MOTORS})
    # The wind starts the gust's clock: only once the law is up (seconds under load).
    nodes["controller"].wait_for_output(r"law lqr, holding Q", timeout=STARTUP_S)
    nodes["simulator"].wait_for_output(r"kite at Γ", timeout=STARTUP_S)
    nodes["wind"] = hosts.start(launch, "b", "wind", params_file=wind.get("params_file"),
                                params={"rate_hz": 20.0, **wind.get("params", {})})
    try:
        wait_recording(nodes["recorder"], WALL_TOPICS)
    except AssertionError as error:
        raise AssertionError(f"{error}\n{logs(nodes)}") from None
    return nodes


def test_two_hosts_hold_the_altitude_through_a_gust_on_the_wall_clock(hosts, launch, tmp_path):
    bag = tmp_path / "bag"
    # Host a's links through discovery: over UDP the topic names go by in clear (the same
    # sniffer finds none under TLS, test_secure).
    sniffer = hosts.start(launch, "a", "sniffer", command=[
        sys.executable, "-c", netns.SNIFFER, "bridle_angle_cmd", str(SNIFF_S)])
    sniffer.wait_for_output("sniffing", timeout=STARTUP_S)
    nodes = start_wall_clock_suite(hosts, launch, bag, GUST)
    time.sleep(FLY_S)
    codes = stop(nodes)
    assert codes == dict.fromkeys(codes, 0), logs(nodes)
    with BagReader(bag) as reader:
        decoded = decode_messages(reader, WALL_TOPICS)
    assert_gust_held(decoded, nodes, "two hosts, wall clock")
    counts = netns.sniffed(sniffer.wait_for_output("sniffed", timeout=SNIFF_S).string)
    print(f"host a's links over the first {SNIFF_S:g} s: {counts}")
    assert counts["udp_with_needle"] > 0 and counts["tcp"] == 0


GUST = {"params_file": GUST_FILE, "params": {"t_start": GUST_AT_S}}


def assert_gust_held(decoded: Mapping[str, list[tuple[int, Any]]],
                     nodes: Mapping[str, harness.NodeProcess], label: str) -> None:
    """Host b's wind and commands reached host a, and Q stayed within 5 cm of the setpoint."""
    commands = [m.data for _, m in decoded["/bridle_angle_cmd"]]
    winds = [m.vector.x for _, m in decoded["/wind"]]
    first_command_ns = decoded["/bridle_angle_cmd"][0][0]
    gust_ns = next(t for t, m in decoded["/wind"] if m.vector.x > 7.0)
    joints = [m for _, m in decoded["/joint_states"]]
    q = np.array([KITE.l * math.sin(m.position[0]) for m in joints])
    delta = np.array([m.position[2] for m in joints])
    r = np.array([m.position[3] for m in joints])
    setpoint = default_setpoint(KITE)
    print(f"\n{label}: {len(commands)} commands from b, {len(winds)} wind samples, "
          f"{len(joints)} states; |Q - setpoint| max {np.abs(q - setpoint).max():.4f} m; "
          f"applied δ {np.degrees(delta.min()):.2f}°..{np.degrees(delta.max()):.2f}°, "
          f"r {r.min():.3f}..{r.max():.3f} m")
    assert first_command_ns < gust_ns, f"the law started after the gust\n{logs(nodes)}"
    # At 20 Hz from the first message to the last, without a hole of 1 s: a count over all of
    # FLY_S would also count the processes' start-up, which load stretches (313 commands in one
    # CI run, against 320 = 0.8 · 20 s · 20 Hz).
    for topic in ("/bridle_angle_cmd", "/wind"):
        times = np.array([t for t, _ in decoded[topic]]) / NS
        span = times[-1] - times[0]
        assert len(times) > 0.8 * span * 20.0 and span > 0.5 * FLY_S, (topic, len(times), span)
        assert np.diff(times).max() < 1.0, (topic, np.diff(times).max())
    assert max(winds) == 7.5 and min(winds) == 7.0
    assert np.degrees(delta.max() - delta.min()) > 1.0  # the law moved the bridle for the gust
    # Held: within 5 cm of the setpoint throughout, as in lockstep (test_closed_loop_nodes).
    assert np.abs(q - setpoint).max() < 0.05


LOSS_PERCENT = 5
SEQUENCE_N = 300


def test_reliable_qos_carries_the_run_through_5_percent_packet_loss(hosts, launch, tmp_path):
    if (reason := netns.nft_available()) is not None:
        pytest.fail(reason) if os.environ.get("CI") == "true" else pytest.skip(reason)
    for host in hosts.net.hosts.values():
        netns.drop_share(host, LOSS_PERCENT)
    bag = tmp_path / "bag"
    topics = [*WALL_TOPICS, "/sequence"]
    nodes = start_wall_clock_suite(hosts, launch, bag, GUST, topics)
    started = time.monotonic()
    # Numbered messages from b at the suite's rate and QoS: which ones reach a's recorder.
    nodes["sequence"] = hosts.start(launch, "b", "sequence", command=[
        sys.executable, "-c", netns.SEQUENCE, str(SEQUENCE_N), "20"])
    nodes["sequence"].wait_for_output(r"sent \d+", timeout=SEQUENCE_N / 20.0 + STARTUP_S)
    time.sleep(max(0.0, FLY_S - (time.monotonic() - started)))
    codes = stop(nodes)
    assert codes == dict.fromkeys(codes, 0), logs(nodes)
    dropped = {name: netns.dropped(host) for name, host in hosts.net.hosts.items()}
    with BagReader(bag) as reader:
        decoded = decode_messages(reader, topics)
    # In log-time order: a repaired sample was received (log time) after its successors.
    numbers = [m.data for _, m in decoded["/sequence"]]
    repaired = sum(1 for before, after in itertools.pairwise(numbers) if after < before)
    print(f"\n{LOSS_PERCENT} % loss: packets dropped {dropped}; /sequence received "
          f"{len(numbers)} of {SEQUENCE_N}, {repaired} of them repaired after their successors")
    assert all(n > 50 for n in dropped.values())  # the rule did drop on both hosts
    assert sorted(numbers) == list(range(SEQUENCE_N))  # reliable: every one, once
    assert_gust_held(decoded, nodes, f"{LOSS_PERCENT} % loss")


LOCKSTEP_S = 6.0
COMPARED = ["/joint_states", "/bridle_angle_cmd/stamped"]


def fly_lockstep(hosts: Hosts, launch: harness.Launcher, bag: Path,
                 place: Mapping[str, str | None]) -> None:
    """The scenario's lockstep run (open loop, gust at 2 s) with each node on ``place[node]``."""
    config = ScenarioConfig(duration_s=LOCKSTEP_S, gust_start_s=2.0, output=bag)
    specs = node_specs(config, bag)
    nodes: dict[str, harness.NodeProcess] = {}

    def start(name: str) -> None:
        spec = specs[name]
        params_file = next(iter(spec.params_files), None)
        nodes[name] = hosts.start(launch, place[name], name,
                                  command=[harness.BIN / spec.executable], params=spec.params,
                                  params_file=params_file)

    start("recorder")
    nodes["watcher"] = hosts.start(launch, place["simulator"], "watcher",
                                   command=[sys.executable, "-c", netns.WATCHER])
    nodes["recorder"].wait_for_output("recording to", timeout=STARTUP_S)
    start("simulator")
    start("controller")
    wait_recording(nodes["recorder"], [t for t in config.topics
                                       if t in specs["simulator"].publishes + specs["controller"]
                                       .publishes and t != "/bridle_length_cmd"])
    start("wind")
    end_ns = round((SIM_START_S + LOCKSTEP_S) * NS)
    deadline = time.monotonic() + 60.0
    while netns.last_clock_ns(nodes["watcher"].output()) < end_ns:
        assert time.monotonic() < deadline, f"lockstep run stalled\n{logs(nodes)}"
        assert all(n.returncode is None for n in nodes.values()), logs(nodes)
        time.sleep(0.1)
    # The simulator holds at the end: wait for the recorder to write what it was sent.
    last = cpu_seconds(nodes["recorder"].pid)
    for _ in range(40):
        time.sleep(0.25)
        now = cpu_seconds(nodes["recorder"].pid)
        if now - last < 0.01:
            break
        last = now
    codes = stop(nodes)
    assert all(code == 0 for code in codes.values()), f"{codes}\n{logs(nodes)}"


def recorded(bag: Path) -> dict[str, dict[int, bytes]]:
    """topic → {stamp in ns: CDR bytes} of the compared topics."""
    from rclpy.serialization import deserialize_message

    out: dict[str, dict[int, bytes]] = {topic: {} for topic in COMPARED}
    with BagReader(bag) as reader:
        from kite_ros.bag_ros import message_class

        classes = {t: message_class(reader.topic(t).type) for t in COMPARED}
        for message in reader.messages(COMPARED):
            stamp = deserialize_message(message.data, classes[message.topic]).header.stamp
            out[message.topic][stamp.sec * NS + stamp.nanosec] = bytes(message.data)
    return out


def test_a_lockstep_run_over_two_hosts_records_what_one_host_records(hosts, launch, tmp_path):
    one = tmp_path / "one_host"
    two = tmp_path / "two_hosts"
    fly_lockstep(hosts, launch, one, dict.fromkeys(("recorder", "simulator", "controller",
                                                    "wind")))
    fly_lockstep(hosts, launch, two, {"recorder": "a", "simulator": "a",
                                      "controller": "b", "wind": "b"})
    single, split = recorded(one), recorded(two)
    ticks = round(LOCKSTEP_S * RATE_HZ)
    for topic in COMPARED:
        differ = [k for k in single[topic] if split[topic].get(k) != single[topic][k]]
        only = {run: sorted(set(a) - set(b)) for run, a, b in (
            ("one host", single[topic], split[topic]), ("two hosts", split[topic], single[topic]))}
        print(f"{topic}: {len(single[topic])} messages on one host, {len(split[topic])} on two; "
              f"{len(differ)} differ; stamps (ns) on one run only: {only}")
        assert len(single[topic]) >= ticks and sorted(single[topic]) == sorted(split[topic])
        assert differ == []


PARTITION_S = 5.0


def test_a_partition_of_5_s_is_flagged_flown_through_and_healed(hosts, launch, tmp_path):
    bag = tmp_path / "bag"
    nodes = start_wall_clock_suite(hosts, launch, bag, {})
    nodes["controller"].wait_for_output("commanding", timeout=STARTUP_S)
    time.sleep(4.0)
    cut_ns = time.time_ns()
    hosts.net.link("a", up=False)
    time.sleep(PARTITION_S)
    hosts.net.link("a", up=True)
    healed_ns = time.time_ns()
    time.sleep(8.0)
    stopping_ns = time.time_ns()  # the wind stops first: later states may flag it stale
    codes = stop(nodes)
    assert codes == dict.fromkeys(codes, 0), logs(nodes)

    with BagReader(bag) as reader:
        decoded = decode_messages(reader, WALL_TOPICS)
    flight = [(t, json.loads(m.data)) for t, m in decoded["/flight_state"]]
    during = [f for t, f in flight if cut_ns + 2 * NS < t < healed_ns]
    after = [f for t, f in flight if healed_ns + 4 * NS < t < stopping_ns]
    commands_after = [t for t, _ in decoded["/bridle_angle_cmd"] if t > healed_ns]
    joints = decoded["/joint_states"]
    # The simulator's own topics reach the recorder on its host throughout: every period.
    stamps = np.array([m.header.stamp.sec * NS + m.header.stamp.nanosec for _, m in joints])
    gaps = np.diff(stamps) / NS
    q = np.array([KITE.l * math.sin(m.position[0]) for _, m in joints])
    print(f"\npartition {PARTITION_S:g} s: {len(during)} flight states during it, wind_stale "
          f"{sum(f['wind_stale'] for f in during)}, command_stale "
          f"{sum(bool(f.get('command_stale')) for f in during)}; first command "
          f"{(commands_after[0] - healed_ns) / NS if commands_after else None} s after healing;"
          f" largest state gap {gaps.max():.3f} s; |Q - setpoint| max "
          f"{np.abs(q - default_setpoint(KITE)).max():.4f} m")
    assert during and all(f["wind_stale"] for f in during), logs(nodes)
    assert all(f["command_stale"] for f in during), logs(nodes)
    assert not any(f["frozen"] for _, f in flight)
    assert gaps.max() < 1.5 / 20.0, "the recorder lost states published on its own host"
    # What b sent reached a's recorder except while the link was down: no other gap in the wind.
    wind_ns = [t for t, _ in decoded["/wind"]]
    lost = [(t0, t1) for t0, t1 in itertools.pairwise(wind_ns) if t1 - t0 > NS
            and not (cut_ns - NS < t0 and t1 < healed_ns + 2 * NS)]
    assert lost == [], "wind samples lost outside the partition"
    # Healed: wind and commands flow again and neither is stale.
    assert commands_after and (commands_after[0] - healed_ns) / NS < 5.0, logs(nodes)
    assert after and not any(f["wind_stale"] or f["command_stale"] for f in after)
    assert np.all(np.isfinite(q))


@pytest.mark.netns
def test_no_kite_namespace_is_left_behind():
    """Runs last in this file: every namespace, link and folder the tests made is gone."""
    netns.require()
    assert netns.leftovers() == []
