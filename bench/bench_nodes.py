"""Benchmark of the node suite over DDS on loopback (not a test): speed, round trip, CPU, start-up.

    .venv/bin/python bench/bench_nodes.py [--baseline-ref main] [--lockstep-s 120]
        [--realtime-s 10] [--profile DIR]

Each phase runs the **baseline** (the nodes of git ref ``--baseline-ref``, checked out into a
temporary worktree and imported from it with ``PYTHONPATH``, on this venv) and this tree's nodes,
one after the other in the same run, so that the ratios hold on a loaded machine:

- ``new``: this tree with the options that cost speed as they were (every topic at full rate);
  in lockstep the wind node sends each sample one period ahead (``sample_ahead``).
- ``new, telemetry 5 Hz``: the same, and the simulator's ``telemetry_rate_hz: 5``.

1. Real time (``clock_mode: wall``, 50 Hz, wind and controller): the CPU of each node, and the
   publish period as the probe receives ``/pose``.
2. Lockstep, the nodes of ``kite-scenario`` (20 Hz, section-6 gust, open loop) with the
   recorder recording every topic: the speed-up (sim s per wall s, from the first tick, so
   without start-up), the loop round trip (tick → wind → controller → simulator → tick: the wall
   time between successive new ``/clock`` ticks, median and p99) and the CPU of each node (share
   of a core, and ms a period).
3. The same in one ``kite-suite`` process (recorder, simulator, controller, wind).
   ``loop`` and ``loop-composed``: phases 2 and 3 without the recorder, the loop alone (wind,
   controller, simulator; the recorder is not in it, but its readers and its acknowledgements
   cost the loop's processes CPU at every tick); the same speed-up, round trip and CPU. No bag,
   so no ``/joint_states`` comparison there and no hops: the recorded phases check the flight.
4. Start-up: the wall time from exec to each node's first message (wind ``/wind``, simulator
   ``/pose``, controller ``/bridle_angle_cmd``; started together, wall clock) and from
   ``kite-scenario`` to its first ``/clock`` tick.

The baseline's runs leave out the parameters of this tree's scenario that its nodes lack
(:func:`unknown_parameters`: ``lockstep_recorder`` before 75994bf, so its separate recorder
process is not waited for and may lose messages; the ``/joint_states`` line says how many it kept).

``--repeat N``: each lockstep phase flies its variants in turn N times (baseline, new, 5 Hz,
baseline, ...) and prints each round and the median of the rounds' ratios.

``--profile DIR``: py-spy (the ``bench`` extra, or one on ``PATH``) samples every process of
the lockstep phases (``new``) for a few seconds; the top frames are printed and the raw stacks
left in ``DIR/<phase>`` (``lockstep``, ``composed``, ``loop``, ``loop-composed``).
``--hops``: where a lockstep period's wall time goes, from the publish times the recorder stored
(tick → the controller's answer → the simulator's state → the next tick, and the wind's next
sample), medians and p90; the recorded phases only. All runs are in a private ROS domain,
loopback only (the test harness); every phase is bounded by a wall-time limit.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

import harness

from kite_ros import bringup, ros_env, scenario

BIN = Path(sys.executable).parent
TICK_S = os.sysconf("SC_CLK_TCK")
PROFILE_S = 5.0


class Variant:
    """Which code a run uses (``env``: the baseline's PYTHONPATH) and the extra parameters.

    ``unknown``: parameters this tree's scenario sets that the variant's nodes do not have
    (the baseline's refuse them), left out.
    """

    def __init__(self, label: str, env: Mapping[str, str] | None = None,
                 params: Mapping[str, Mapping[str, Any]] | None = None,
                 unknown: tuple[str, ...] = ()) -> None:
        self.label, self.env, self.params = label, dict(env or {}), dict(params or {})
        self.unknown = unknown

    def extra(self, node: str, lockstep: bool) -> dict[str, Any]:
        extra = dict(self.params.get(node, {}))
        if not lockstep:
            extra.pop("sample_ahead", None)  # wall clock: it does nothing
        return extra


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK_S


def stats_ms(values_s: Any) -> str:
    v = np.asarray(values_s) * 1e3
    return (f"median {np.median(v):.2f} ms, p99 {np.percentile(v, 99):.2f} ms "
            f"(n = {len(v)})")


def cpu_text(cpu: Mapping[str, float]) -> str:
    return ", ".join(f"{name} {value * 100:.1f} %" for name, value in cpu.items())


def launch(launcher: Any, variant: Variant, name: str, executable: str,
           files: tuple[Any, ...] = (), params: Mapping[str, Any] | None = None,
           arguments: tuple[str, ...] = ()) -> Any:
    command = [str(BIN / executable), *arguments, *bringup.ros_args(params, list(files), {})]
    return launcher(name, executable=command, env=variant.env)


def realtime(launcher: Any, probe: Any, variant: Variant, seconds: float) -> dict[str, float]:
    from geometry_msgs.msg import PoseStamped

    pose = probe.subscribe("/pose", PoseStamped)
    nodes = {name: launch(launcher, variant, name, f"kite-{name}",
                          params={**({"speed": 7.0} if name == "wind" else {}),
                                  **variant.extra(name, False)})
             for name in ("wind", "controller", "simulator")}
    assert probe.wait_for_publishers("/pose", 1, timeout=60), nodes["simulator"].output()
    probe.spin_for(2.0)  # let start-up settle
    pose.clear()
    cpu0 = {name: cpu_seconds(node.pid) for name, node in nodes.items()}
    wall0 = time.monotonic()
    probe.spin_for(seconds)
    wall = time.monotonic() - wall0
    cpu = {name: (cpu_seconds(node.pid) - cpu0[name]) / wall for name, node in nodes.items()}
    arrivals = np.diff(pose.times)
    print(f"  {variant.label}: CPU {cpu_text(cpu)}; /pose period {stats_ms(arrivals)}, "
          f"jitter (std) {np.std(arrivals) * 1e3:.2f} ms")
    for node in nodes.values():
        node.stop()
    return cpu


def lockstep(launcher: Any, probe: Any, variant: Variant, sim_seconds: float, limit_s: float,
             composed: bool, bag: Path, profile: Path | None = None,
             hops: bool = False, record: bool = True) -> float:
    """Fly the scenario's nodes in lockstep; return the speed-up (sim s per wall s).

    ``record`` false: without the recorder (and the simulator waits for no acknowledgement).
    """
    from rosgraph_msgs.msg import Clock

    from kite_ros.nodes.common import topic_qos

    config = scenario.ScenarioConfig(duration_s=sim_seconds, law="open_loop", composed=composed)
    specs = scenario.node_specs(config, bag)
    left_out = (*variant.unknown, *(() if record else ("lockstep_recorder",)))
    specs = {name: replace(spec, params={
        **{k: v for k, v in spec.params.items() if k not in left_out},
        **variant.extra(name, True)}) for name, spec in specs.items()
        if record or name != "recorder"}
    clock = probe.subscribe("/clock", Clock, topic_qos(clock=True))
    if composed:
        suite = scenario.composed_spec(specs)
        nodes = {"suite": launch(launcher, variant, "suite", suite.executable,
                                 suite.params_files, suite.params, suite.arguments)}
        simulator = nodes["suite"]
    else:
        nodes = {}
        for name in ("recorder", "simulator", "controller", "wind"):
            if name not in specs:
                continue
            spec = specs[name]
            nodes[name] = launch(launcher, variant, name, spec.executable, spec.params_files,
                                 spec.params)
            if name == "recorder":
                nodes[name].wait_for_output("recording", timeout=60)
        simulator = nodes["simulator"]
    simulator.wait_for_output("lockstep: answering nodes found, starting", timeout=120)
    assert probe.spin_until(lambda: len(clock) > 0, 60), simulator.output()
    cpu0 = {name: cpu_seconds(node.pid) for name, node in nodes.items()}
    wall0 = time.monotonic()

    def sim_t() -> float:
        c = clock.messages[-1].clock
        return c.sec + c.nanosec * 1e-9 - scenario.SIM_START_S

    t_start = sim_t()
    spies = []
    if profile is not None:
        profile.mkdir(parents=True, exist_ok=True)
        spies = [subprocess.Popen(
            [py_spy(), "record", "--pid", str(node.pid), "-d", f"{PROFILE_S:g}",
             "-r", "250", "-f", "raw", "--nonblocking", "-o", str(profile / f"{name}.txt")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for name, node in nodes.items()]
    done = probe.spin_until(lambda: sim_t() >= sim_seconds - 1e-6, limit_s)
    wall = time.monotonic() - wall0
    cpu = {name: (cpu_seconds(node.pid) - cpu0[name]) / wall for name, node in nodes.items()}
    for spy in spies:
        spy.wait()
    flown = sim_t() - t_start
    ticks = np.array([c.clock.sec + c.clock.nanosec * 1e-9 for c in clock.messages])
    times = np.array(clock.times)
    new = np.r_[0, np.flatnonzero(np.diff(ticks) > 0) + 1]  # a repeated tick is a retry
    period = np.diff(times[new]) / np.maximum(
        np.round(np.diff(ticks[new]) * scenario.RATE_HZ), 1)
    timeouts = "time-outs" in simulator.output()
    # CPU a period (ms): less noisy than the speed on loaded cores, which it bounds.
    per_period = {name: share * wall / max(flown * scenario.RATE_HZ, 1) * 1e3
                  for name, share in cpu.items()}
    print(f"  {variant.label}: {flown:.1f} s of sim time in {wall:.2f} s wall"
          f"{'' if done else ' (wall-time limit reached)'}: speed-up {flown / wall:.1f}x; "
          f"round trip {stats_ms(period)}; CPU {cpu_text(cpu)}; CPU a period "
          + ", ".join(f"{name} {ms:.2f}" for name, ms in per_period.items())
          + f" (all {sum(per_period.values()):.2f} ms)"
          f"{'; lockstep time-outs!' if timeouts else ''}")
    # As kite-scenario: the simulator holds at the end, and the recorder, which lags under
    # load, writes what it was sent before the writers go (stopped at once, a bench bag at load
    # 4-5 kept 573 of 601 /joint_states).
    if record:
        recorder = nodes["suite" if composed else "recorder"]
        idle = scenario.COMPOSED_IDLE_CPU if composed else scenario.RECORDER_IDLE_CPU
        if not bringup.went_idle(recorder.pid, idle):
            print("  warning: the recorder was still busy after 10 s; stopping anyway")
    for name in reversed(list(nodes)):
        nodes[name].stop()
    if hops and record:
        print(f"    hops: {hop_timeline(bag)}")
    return flown / wall


def joint_states(bag: Path) -> dict[int, tuple[float, ...]]:
    """The recorded ``/joint_states`` positions and velocities by stamp (ns)."""
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic == "/joint_states"]
        for connection, _, raw in reader.messages(connections=connections):
            m = reader.deserialize(raw, connection.msgtype)
            out[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = (
                *m.position, *m.velocity)
    return out


def publish_times(bag: Path) -> dict[str, dict[int, int]]:
    """Per lockstep topic, each stamp's first publish time (ns, the publisher's clock).

    The recorder stores every message's ``source_timestamp`` as its MCAP publish time.
    """
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    types = {"/clock": Clock, "/bridle_angle_cmd/stamped": JointState,
             "/joint_states": JointState, "/wind": None}
    out: dict[str, dict[int, int]] = {topic: {} for topic in types}
    for path in sorted(bag.glob("*.mcap")):
        with path.open("rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(topics=list(types)):
                kind = types[channel.topic]
                if kind is None:  # a Vector3Stamped: the stamp is the CDR's first 8 bytes
                    sec, nanosec = np.frombuffer(message.data, "<i4", 2, 4)
                    stamp = int(sec) * 10**9 + int(nanosec)
                else:
                    m = deserialize_message(message.data, kind)
                    stamp = stamp_of(m.clock if kind is Clock else m.header.stamp)
                out[channel.topic].setdefault(stamp, message.publish_time)
    return out


def stamp_of(stamp: Any) -> int:
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def hop_timeline(bag: Path) -> str:
    """Where a lockstep period's wall time goes, from the recorded publish times (medians).

    For each tick k: ``/clock`` k out → the controller's stamped answer k out → the
    simulator's ``/joint_states`` k+1 out → ``/clock`` k+1 out; and ``/clock`` k → the wind
    sample k+1 (the wind node's hop, off the loop with ``sample_ahead``).
    """
    pub = publish_times(bag)
    period = round(1e9 / scenario.RATE_HZ)
    hops: dict[str, list[int]] = collections.defaultdict(list)
    for k in sorted(pub["/clock"])[5:-5]:  # not the start and the end hold
        c, cmd = pub["/clock"][k], pub["/bridle_angle_cmd/stamped"].get(k)
        js, nxt = pub["/joint_states"].get(k + period), pub["/clock"].get(k + period)
        if cmd is None or js is None or nxt is None:
            continue
        hops["tick -> answer (controller)"].append(cmd - c)
        hops["answer -> joint_states (simulator)"].append(js - cmd)
        hops["joint_states -> tick (simulator)"].append(nxt - js)
        wind = pub["/wind"].get(k + period)
        if wind is not None:
            hops["tick -> next wind sample (wind)"].append(wind - c)
    return "; ".join(f"{name} {np.median(v) / 1e6:.2f} ms (p90 {np.percentile(v, 90) / 1e6:.2f})"
                     for name, v in hops.items())


def same_flight(runs: Mapping[str, Path]) -> str:
    """Whether each run's recorded states are the baseline's, bit for bit, at common stamps."""
    states = {label: joint_states(bag) for label, bag in runs.items()}
    base = states.pop("baseline")
    rows = []
    for label, run in states.items():
        common = sorted(set(base) & set(run))
        same = all(base[t] == run[t] for t in common)
        rows.append(f"{label}: {'identical' if same else 'DIFFERENT'} ({len(common)} states"
                    + ("" if len(base) == len(run) == len(common) else
                       f"; the baseline's bag {len(base)}, this one's {len(run)}") + ")")
    return "; ".join(rows)


def first_messages(launcher: Any, probe: Any, variant: Variant, limit_s: float) -> dict[str, float]:
    """Exec → first message of each node, all three started together (wall clock)."""
    from geometry_msgs.msg import PoseStamped, Vector3Stamped
    from std_msgs.msg import Float64

    inboxes = {"wind": probe.subscribe("/wind", Vector3Stamped),
               "simulator": probe.subscribe("/pose", PoseStamped),
               "controller": probe.subscribe("/bridle_angle_cmd", Float64)}
    start = time.monotonic()
    nodes = {name: launch(launcher, variant, name, f"kite-{name}",
                          params={"speed": 7.0} if name == "wind" else None)
             for name in inboxes}
    first: dict[str, float] = {}

    def all_in() -> bool:
        for name, inbox in inboxes.items():
            if name not in first and len(inbox):
                first[name] = inbox.times[0] - start
        return len(first) == len(inboxes)

    probe.spin_until(all_in, limit_s)
    for node in nodes.values():
        node.stop()
    return first


def scenario_first_tick(probe: Any, variant: Variant, session: Any, out: Path,
                        limit_s: float) -> float:
    """``kite-scenario`` → its first ``/clock`` tick (wall s)."""
    from rosgraph_msgs.msg import Clock

    from kite_ros.nodes.common import topic_qos

    clock = probe.subscribe("/clock", Clock, topic_qos(clock=True))
    start = time.monotonic()
    process = subprocess.Popen(
        [str(BIN / "kite-scenario"), "--law", "open_loop", "--duration", "2",
         "--domain-id", str(session.domain_id), "--output", str(out / "bag"),
         "--log-dir", str(out / "log")],
        env=session.env(variant.env), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)
    try:
        probe.spin_until(lambda: len(clock) > 0, limit_s)
        first = clock.times[0] - start if len(clock) else float("nan")
        process.wait(timeout=limit_s)
    finally:
        if process.poll() is None:
            process.terminate()
            process.wait(timeout=30)
    return first


def py_spy() -> str:
    """The py-spy executable: this venv's (the ``bench`` extra), else the first on ``PATH``."""
    own = BIN / "py-spy"
    found = str(own) if own.exists() else shutil.which("py-spy")
    if found is None:
        raise SystemExit("--profile needs py-spy (the bench extra, or one on PATH)")
    return found


def top_frames(path: Path, n: int = 8) -> list[str]:
    """py-spy raw stacks: the frames with the most samples in them (inclusive), and own."""
    inclusive: collections.Counter[str] = collections.Counter()
    own: collections.Counter[str] = collections.Counter()
    total = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        samples = int(count)
        total += samples
        frames = [re.sub(r" \(/.*?/((site-packages|kite_ros)/)", r" (\1", f)
                  for f in stack.split(";")]
        for frame in set(frames):
            inclusive[frame] += samples
        own[frames[-1]] += samples
    rows = [f"    {100 * k / total:5.1f} % in  {f}" for f, k in inclusive.most_common(40)
            if not re.match(r"<module>|main |run_node|spin |SingleThreadedExecutor|Task\.|"
                            r"await_or_execute|Executor\._(take|make)|_bootstrap|run ", f)][:n]
    rows += [f"    {100 * k / total:5.1f} % own {f}" for f, k in own.most_common(4)]
    return rows


def unknown_parameters(base: Path) -> tuple[str, ...]:
    """The simulator parameters this tree's scenario may set that the tree at ``base`` lacks."""
    tables = (base / "kite_ros" / "nodes" / "simulator_tables.py").read_text()
    return tuple(name for name in ("lockstep_recorder",) if f'"{name}"' not in tables)


def baseline_tree(ref: str, root: Path) -> Path:
    """A detached worktree of ``ref`` under ``root``."""
    repo = Path(__file__).resolve().parent.parent
    path = root / "baseline"
    subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", "--quiet", str(path),
                    ref], check=True)
    return path


def phase(title: str, variants: list[Variant], run: Callable[[Variant], Any],
          log_dir: Path, session: Any) -> dict[str, Any]:
    """Run each variant in turn, with a probe and a launcher of its own; ``title`` first."""
    if title:
        print(title, flush=True)
    results = {}
    for variant in variants:
        probe = harness.Probe("kite_bench")
        launcher = harness.Launcher(log_dir, session)
        try:
            results[variant.label] = run(variant, launcher, probe)
        finally:
            launcher.stop_all()
            probe.close()
        sys.stdout.flush()
    return results


LOCKSTEP_PHASES = (("lockstep", "2", False, True), ("composed", "3", True, True),
                   ("loop", "3a", False, False), ("loop-composed", "3b", True, False))
"""The lockstep phases: ``--phases`` name, number, in one process, with the recorder."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline-ref", default="main",
                        help="git ref of the baseline nodes (default main)")
    parser.add_argument("--realtime-s", type=float, default=10.0)
    parser.add_argument("--lockstep-s", type=float, default=120.0, help="sim seconds to fly")
    parser.add_argument("--limit-s", type=float, default=300.0, help="wall-time limit a run")
    parser.add_argument("--profile", type=Path, help="py-spy the lockstep nodes into DIR")
    parser.add_argument("--hops", action="store_true",
                        help="lockstep: the median wall time of each hop, from the bag")
    parser.add_argument("--repeat", type=int, default=1,
                        help="lockstep phases: fly the variants in turn this many times, "
                             "and give the median ratio")
    parser.add_argument("--phases",
                        default="realtime,lockstep,composed,loop,loop-composed,startup")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="kite_ros-bench-"))
    if args.profile:
        args.profile.mkdir(parents=True, exist_ok=True)
    log_dir = work / "log"
    log_dir.mkdir()
    base = baseline_tree(args.baseline_ref, work)
    session = harness.configure(log_dir)
    commit = subprocess.check_output(["git", "-C", str(base), "rev-parse", "--short", "HEAD"],
                                     text=True).strip()
    print(f"ROS_DOMAIN_ID={session.domain_id} (loopback only), logs in {log_dir}; baseline "
          f"{args.baseline_ref} = {commit}; "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    # The baseline's own Fast DDS profile too: the transports are part of the code measured.
    baseline = Variant("baseline", env={
        "PYTHONPATH": str(base),
        "FASTDDS_DEFAULT_PROFILES_FILE": str(base / "config" / ros_env.PROFILE_NAME)},
        unknown=unknown_parameters(base))
    ahead = {"wind": {"sample_ahead": True}}
    new = Variant("new", params=ahead)
    decimated = Variant("new, telemetry 5 Hz",
                        params={**ahead, "simulator": {"telemetry_rate_hz": 5.0}})
    variants = [baseline, new, decimated]
    phases = args.phases.split(",")
    bags = iter(range(1000))
    try:
        if "realtime" in phases:
            cpu = phase(f"1. real time, 50 Hz, {args.realtime_s:g} s (CPU: share of one core)",
                        variants, lambda v, launcher, probe: realtime(
                            launcher, probe, v, args.realtime_s), log_dir, session)
            for label in (new.label, decimated.label):
                ratio = cpu[label]["simulator"] / cpu["baseline"]["simulator"]
                print(f"  simulator CPU, {label}: {ratio:.2f}x the baseline's")
        for name, number, composed, record in LOCKSTEP_PHASES:
            if name not in phases:
                continue
            layout = "one kite-suite process" if composed else "one process per node"
            what = "every topic recorded" if record else "no recorder (the loop alone)"
            print(f"{number}. lockstep, kite-scenario's nodes, {what}, {layout}, "
                  f"{args.lockstep_s:g} s of sim time", flush=True)
            ratios: dict[str, list[float]] = collections.defaultdict(list)
            for round_ in range(args.repeat):
                bag_of: dict[str, Path] = {}
                speed = phase(
                    f" round {round_ + 1} of {args.repeat} (load average "
                    f"{os.getloadavg()[0]:.1f})" if args.repeat > 1 else "", variants,
                    lambda v, launcher, probe, composed=composed, record=record,
                    bag_of=bag_of, name=name, first=round_ == 0: lockstep(
                        launcher, probe, v, args.lockstep_s, args.limit_s, composed,
                        bag_of.setdefault(v.label, work / f"bag{next(bags)}"),
                        args.profile / name if args.profile and v is new and first else None,
                        args.hops, record),
                    log_dir, session)
                if record:
                    print(f"  /joint_states against the baseline's: {same_flight(bag_of)}")
                for label in (new.label, decimated.label):
                    ratios[label].append(speed[label] / speed["baseline"])
                    print(f"  speed-up, {label}: {ratios[label][-1]:.2f}x the baseline's")
            if args.repeat > 1:
                for label, values in ratios.items():
                    print(f"  speed-up, {label}, median of {args.repeat} rounds: "
                          f"{np.median(values):.2f}x the baseline's "
                          f"({', '.join(f'{v:.2f}' for v in values)})")
        if args.profile:
            for path in sorted(args.profile.glob("*/*.txt")):
                print(f"  py-spy, {path.parent.name}/{path.stem} (lockstep, {new.label}):")
                print("\n".join(top_frames(path)))
        if "startup" in phases:
            firsts = phase("4. start-up: exec -> first message (s)", [baseline, new],
                           lambda v, launcher, probe: first_messages(launcher, probe, v,
                                                                     args.limit_s),
                           log_dir, session)
            for label, first in firsts.items():
                print(f"  {label}: " + ", ".join(f"{n} {t:.2f}" for n, t in first.items()))
            ticks = phase("   kite-scenario -> first /clock tick (s)", [baseline, new],
                          lambda v, launcher, probe: scenario_first_tick(
                              probe, v, session, work / f"scenario{next(bags)}", args.limit_s),
                          log_dir, session)
            print("  " + ", ".join(f"{label} {t:.2f}" for label, t in ticks.items()))
        print(f"load average at the end {os.getloadavg()[0]:.1f}")
    finally:
        session.close()
        subprocess.run(["git", "-C", str(base), "worktree", "remove", "--force", str(base)],
                       check=False)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
