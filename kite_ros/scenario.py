"""The main job, ``kite-scenario`` (``make run``): the paper's section-6 gust, flown by the suite.

Brings up, through :mod:`kite_ros.bringup`, in one private loopback domain:

- ``recorder``: the suite's topics into ``bags/<name>/`` (wall-clock log times; every message
  carries its sim-time stamp);
- ``controller``: the law of ``--law`` (default: see below), answering every ``/clock`` tick
  (lockstep, sim time); a feedback law gets r free in ``--r-range`` (default 0.7–1.3 m, the
  reel's range; ``--fixed-r`` keeps r at the kite's), the simulator's reel on;
- ``simulator``: the kite, the clock of the run, in lockstep: each period waits for the
  controller's command and the wind sample of that tick, so the run is reproducible and as fast
  as the machine allows (``--realtime``: no faster than the wall clock);
- ``wind``: ``config/wind_section6_gust.yaml`` (7 → 7.5 m/s from t = 30 s, 5 s rise) on sim
  time, sampled at the simulator's rate.

Simulator and controller take ``config/scenario_section6_gust.yaml`` (the Table 1 kite, the
bridle within the paper's 38.5°–55°), with the tick at 20 Hz (the controller's own rate).

It runs ``--duration`` seconds of sim time (default 120), stops the nodes (recorder last, so the
bag keeps everything), reads the bag back and prints a summary: topics and counts, the height of
Q (l·sin Γ, what the law holds) against its setpoint (peak, final and RMS error), the centre of
mass's altitude before and after the gust, the δ (and r) range applied and commanded,
saturation and the time at a limit, where the bag is.
With no ``--law`` (the main job, ``make run``) it flies twice, :data:`COMPARED_LAWS`: the paper's
open loop and the best closed-loop law (lqr, r free), two lockstep runs and two bags
(``<bag>_open_loop``, ``<bag>_lqr``), and prints their errors side by side.
``--composed`` runs the four nodes in one ``kite-suite`` process (one executor) instead of one
process each; the lockstep bag is the same, bit for bit.
``--kites N`` flies a fleet instead (README, "Fleet"): the recorder, ``kite-fleet-simulator``
(N kites in ``/kite1`` … ``/kiteN``, their wind its own: the gust for all, or with
``--turbulence SIGMA`` each kite's seeded turbulence) and ``kite-fleet-controller`` (the law per
kite); it records ``--topics`` (default: the key topics) for every kite.
SIGINT or SIGTERM ends the run early the same way: the bag is finalised and summarised.

Start order and end
    Nothing is published before the first tick, and the lockstep simulator holds it (it starts
    with ``lockstep_hold`` true). Every node starts at once; once the recorder has subscribed
    to all their topics, the bring-up releases the hold, and the simulator starts when its
    writers have matched every subscription the graph shows: no fixed wait, and no topic
    misses its first samples. A sample a node missed while the writers matched the readers
    comes again while sim time stands still (the wind's repeats, the simulator's ``/clock``
    repeats). A fleet is held and released the same way.
    At the end the simulator holds on its own at the last tick (``end_time_s``, so the bag
    covers exactly ``--duration`` however loaded the machine); once the recorder has caught up
    the wind, the controller and the simulator stop together, then the recorder
    (:data:`STOP_ORDER`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any

from kite_ros.bringup import Bringup, Interrupted, NodeError, NodeSpec, claim_domain_id
from kite_ros.ros_env import config_dir

NS = 1_000_000_000

DEFAULT_DURATION_S = 120.0
RATE_HZ = 20.0
"""Simulator publish rate, wind rate and lockstep tick (the controller's own default, 20 Hz)."""

SIM_START_S = 1.0
"""Sim time of the initial state (ROS reads a zero time as "no clock yet")."""

WIND_FILE = "wind_section6_gust.yaml"
SCENARIO_FILE = "scenario_section6_gust.yaml"
"""Simulator and controller parameters of the section-6 scenario: the bridle moves within the
paper's 38.5°–55°, so the law saturates during the gust, as the paper reports."""

SIMULATOR_TOPICS = ("/pose", "/line_angle", "/joint_states", "/altitude", "/bridle_angle",
                    "/bridle_length", "/angle_of_attack", "/line_tension", "/flight_state",
                    "/markers", "/clock")
CONTROLLER_TOPICS = ("/bridle_angle_cmd", "/bridle_angle_cmd/stamped", "/saturated",
                     "/bridle_length_cmd")
WIND_TOPICS = ("/wind", "/wind/true")
TF_TOPICS = ("/tf",)
"""world → kite: the simulator's where tf2_msgs is installed, else the recorder's, from /pose."""
ALL_TOPICS = SIMULATOR_TOPICS + CONTROLLER_TOPICS + WIND_TOPICS + TF_TOPICS

COMPARED_LAWS = ("open_loop", "lqr")
"""The main job's two runs: the paper's law and the best closed-loop law."""

DEFAULT_R_RANGE = (0.7, 1.3)
"""r free within this (m) for a law other than open_loop, unless ``--fixed-r``: the reel's
range (:class:`kite_ros.actuator.ReelParams`), the issue's 0.7–1.3 m."""

KEY_TOPICS = ("/wind", "/pose", "/joint_states", "/bridle_angle_cmd/stamped")
"""What the committed reference bag keeps: the wind, the state (pose, Γ, θ, applied δ) and the
command, one message each per tick (about 400 KiB for the 120 s run)."""

WATCH_PERIOD_S = 0.05
"""Wall time (s) between two looks of the orchestrator at ``/clock`` while the run flies."""

STOP_ORDER = (("wind", "controller", "simulator"), ("recorder",))
"""The nodes are stopped in these groups, one after the other, the nodes of a group at once:
the sources together (the simulator holds at ``end_time_s``, so nothing new is published while
they go), then the recorder, which has acknowledged what they sent (``wait_for_readers``)."""
FLEET_STOP_ORDER = (("fleet_controller",), ("fleet_simulator",), ("recorder",))
"""``--kites``: the controller first, so the fleet waits at a whole tick."""
FLEET_TOPICS = tuple(t for t in SIMULATOR_TOPICS + CONTROLLER_TOPICS + WIND_TOPICS
                     if t not in ("/clock", "/bridle_length_cmd"))
"""Each kite's topics in a fleet (under ``/kite<k>``); ``/clock`` is the fleet's."""
TURBULENCE_MEAN = 7.5
"""``--turbulence``: the mean wind (m/s), the gust's end."""
TURBULENCE_LENGTH_M = 100.0
"""``--turbulence``: the turbulence scale length L_u (m)."""

START_DELAY_S = 2.0
"""Wall time between a lockstep simulator of :func:`node_specs` seeing its inputs and its first
tick: time for the recorder to subscribe (and for the others to match each other). :func:`run`
holds the simulator instead (``lockstep_hold``) until the bring-up has seen the recorder
subscribed to every topic, and releases it (:func:`_open_the_gate`)."""
HELD = {"lockstep_hold": True, "lockstep_start_delay_s": 0.5}
"""How :func:`run` starts the simulator: held. The release hands over the subscriptions the
bring-up's graph shows (``lockstep_subscriptions``), and the first tick waits until the
simulator's writers have matched them: its own graph may not show them yet (each participant
discovers the others on its own, 0.16-0.31 s on loopback; released at once on that view alone,
a clean-clone CI run's fleet bag lost its first tick). The 0.5 s delay is for the other nodes'
writers, whose matches no node here can see: the recorder's readers are discovered by all
writers at the same time."""

RECORDER_IDLE_CPU = 0.05
"""Share of a core under which the recorder's process has caught up (nothing else runs in it)."""
COMPOSED_IDLE_CPU = 0.25
"""The same for ``--composed``, where the other nodes share the recorder's process: their timers
(the recorder's graph scan, the wind's repeats, the controller's) cost about 10 % of a core
while the simulator holds (measured on 2 loaded cores), against ~100 % while the recorder writes."""

RECORDER_ACKS = "/recorder/recorded"
"""The recorder's acknowledgements (its ``~/recorded``), which a lockstep simulator waits for."""

STALL_TIMEOUT_S = 20.0
"""Wall seconds without a new ``/clock`` tick after which the run is declared stalled."""


@dataclass(frozen=True)
class ScenarioConfig:
    """One run of the scenario (see :func:`parse_args` for the command-line flags)."""

    duration_s: float = DEFAULT_DURATION_S
    output: Path | None = None
    control: bool = True
    law: str = "open_loop"
    law_settings: tuple[str, ...] = ()
    """``--law-setting``: the law's own settings, ``name=value`` items (its ``law_settings``)."""
    r_range: tuple[float, float] | None = None
    compare: bool = False
    fixed_r: bool = False
    realtime: bool = False
    gust_start_s: float | None = None
    topics: tuple[str, ...] = ALL_TOPICS
    domain_id: int | None = None
    log_dir: Path | None = None
    composed: bool = False
    kites: int = 0
    """``--kites``: a fleet of this many kites (0: the single-kite suite)."""
    turbulence: float | None = None
    """``--turbulence``: with ``kites``, each kite's own seeded turbulence of this σ (m/s)."""

    def bag_path(self) -> Path:
        """The bag directory: ``--output``, or ``bags/scenario_<date>-<time>``."""
        if self.output is not None:
            return self.output.resolve()
        return (Path("bags") / datetime.now().strftime("scenario_%Y_%m_%d-%H_%M_%S")).resolve()


def node_specs(config: ScenarioConfig, bag: Path) -> dict[str, NodeSpec]:
    """The nodes of a run, by name; the controller only with control on.

    Simulator and controller take :data:`SCENARIO_FILE` (the section-6 kite, motor range and
    lockstep), the wind :data:`WIND_FILE`; the overrides here set the tick rate and what the
    orchestration relies on.
    """
    if config.kites:
        return fleet_specs(config, bag)
    period_s = 1.0 / RATE_HZ
    scenario_file = config_dir() / SCENARIO_FILE
    specs = {
        "recorder": NodeSpec(
            "recorder", "kite-recorder",
            params={"output": str(bag), "topics": list(config.topics),
                    "discovery_period_s": 0.05}),
        "simulator": NodeSpec(
            "simulator", "kite-simulator", params_files=(scenario_file,),
            params={"clock_mode": "sim", "lockstep": True, "publish_rate_hz": RATE_HZ,
                    **_reel(config, simulator=True),
                    "sim_start_time_s": SIM_START_S,
                    # Holds at the last tick: the bag is exactly the duration long.
                    "end_time_s": config.duration_s,
                    "real_time_factor": 1.0 if config.realtime else 0.0,
                    "lockstep_command": config.control,
                    # Wait for the sample of this very tick (stamps are on the tick grid).
                    "lockstep_wind_period_s": period_s,
                    # Never go on without an answer: a slow machine only makes the run slower.
                    "lockstep_timeout_s": 3600.0,
                    "lockstep_start_delay_s": START_DELAY_S, **_recorder_acks(config)},
            publishes=SIMULATOR_TOPICS),
        "wind": NodeSpec(
            "wind", "kite-wind", params_files=(config_dir() / WIND_FILE,),
            params={"use_sim_time": True, "rate_hz": RATE_HZ,
                    **({"t_start": config.gust_start_s}
                       if config.gust_start_s is not None else {})},
            publishes=WIND_TOPICS),
    }
    if config.control:
        specs["controller"] = NodeSpec(
            "controller", "kite-controller", params_files=(scenario_file,),
            params={"use_sim_time": True, "lockstep": True, "lockstep_wind_period_s": period_s,
                    "law": config.law, **_law_settings(config), **_reel(config)},
            publishes=tuple(t for t in CONTROLLER_TOPICS
                            if config.r_range or t != "/bridle_length_cmd"))
    return specs


def fleet_topics(config: ScenarioConfig) -> list[str]:
    """What a fleet run records: each kite's share of ``--topics`` (and ``/clock``)."""
    from kite_ros.fleet import namespaces

    return [*(["/clock"] if "/clock" in config.topics else []),
            *(f"{ns}{topic}" for ns in namespaces(config.kites) for topic in config.topics
              if topic in FLEET_TOPICS)]


def _sections() -> dict[str, dict[str, Any]]:
    """The scenario's and the wind's parameter files, by node section."""
    import yaml

    sections = {}
    for name in (SCENARIO_FILE, WIND_FILE):
        with (config_dir() / name).open() as stream:
            sections.update({node: values["ros__parameters"]
                             for node, values in yaml.safe_load(stream).items()})
    return sections


def fleet_specs(config: ScenarioConfig, bag: Path) -> dict[str, NodeSpec]:
    """The nodes of a ``--kites`` run: recorder, fleet simulator and fleet controller.

    The fleet nodes take the single nodes' sections of :data:`SCENARIO_FILE` (and the wind's
    of :data:`WIND_FILE`, or ``--turbulence``) as overrides: their nodes have other names.
    """
    from kite_ros.fleet import namespaces

    period_s = 1.0 / RATE_HZ
    sections = _sections()
    if config.turbulence is None:
        wind = {**sections["wind"], **({"t_start": config.gust_start_s}
                                       if config.gust_start_s is not None else {})}
    else:
        wind = {"profile": "turbulence", "mean": TURBULENCE_MEAN, "intensity": config.turbulence,
                "length_scale": TURBULENCE_LENGTH_M, "seed": 0}
    # An empty string cannot go on a command line (-p name:=): it is the default anyway.
    simulator = {key: value for key, value in sections["simulator"].items()
                 if key not in ("lockstep_command", "lockstep_wind_period_s") and value != ""}
    return {
        "recorder": NodeSpec(
            "recorder", "kite-recorder",
            params={"output": str(bag), "topics": fleet_topics(config),
                    "discovery_period_s": 0.05}),
        "fleet_simulator": NodeSpec(
            "fleet_simulator", "kite-fleet-simulator",
            params={**simulator, **wind, "kites": config.kites,
                    "wind_per_kite": config.turbulence is not None,
                    "publish_rate_hz": RATE_HZ, "sim_start_time_s": SIM_START_S,
                    "end_time_s": config.duration_s,
                    "real_time_factor": 1.0 if config.realtime else 0.0,
                    "lockstep_timeout_s": 3600.0, "lockstep_start_delay_s": START_DELAY_S,
                    **_recorder_acks(config)},
            publishes=tuple(f"{ns}{topic}" for ns in namespaces(config.kites)
                            for topic in FLEET_TOPICS if topic in SIMULATOR_TOPICS + WIND_TOPICS)
            + ("/clock",)),
        "fleet_controller": NodeSpec(
            "fleet_controller", "kite-fleet-controller",
            params={**sections["controller"], "kites": config.kites, "law": config.law,
                    **_law_settings(config), "lockstep_wind_period_s": period_s},
            publishes=tuple(f"{ns}{topic}" for ns in namespaces(config.kites)
                            for topic in FLEET_TOPICS if topic in CONTROLLER_TOPICS)),
    }


def composed_spec(specs: dict[str, NodeSpec]) -> NodeSpec:
    """The nodes of ``specs`` as one ``kite-suite`` process (``--composed``).

    Each node keeps its own parameters: the files (whose sections are per node) are passed
    once each, and every override is addressed to its node (``-p simulator:lockstep:=true``).
    """
    files: list[str | Path] = []
    for spec in specs.values():
        files += [path for path in spec.params_files if path not in files]
    return NodeSpec(
        "suite", "kite-suite", arguments=("--nodes", ",".join(specs)),
        params_files=tuple(files),
        params={f"{name}:{key}": value for name, spec in specs.items()
                for key, value in spec.params.items()},
        publishes=tuple(topic for spec in specs.values() for topic in spec.publishes),
        nodes=tuple(specs))


def _recorder_acks(config: ScenarioConfig) -> dict[str, Any]:
    """The simulator's ``lockstep_recorder``: wait for a recorder process that records ``/clock``.

    A separate recorder that lags would otherwise lose what the writers' histories no longer
    hold; in one process (``--composed``) the recorder writes each message as it is published.
    """
    if config.composed or "/clock" not in config.topics:
        return {}
    return {"lockstep_recorder": RECORDER_ACKS}


def _law_settings(config: ScenarioConfig) -> dict[str, Any]:
    """The controller's ``law_settings``, when given."""
    return {"law_settings": ", ".join(config.law_settings)} if config.law_settings else {}


def _reel(config: ScenarioConfig, simulator: bool = False) -> dict[str, Any]:
    """The r range's parameters (and, for the simulator, the reel switched on)."""
    if config.r_range is None or not config.control:
        return {}
    r_min, r_max = config.r_range
    return {"r_min": r_min, "r_max": r_max, **({"reel_enabled": True} if simulator else {})}


def motor_range(config_file: str = SCENARIO_FILE) -> tuple[float, float]:
    """The simulator's bridle range in the scenario file, (min, max) in rad."""
    import yaml

    with (config_dir() / config_file).open() as stream:
        values = yaml.safe_load(stream)["simulator"]["ros__parameters"]
    return math.radians(values["delta_min_deg"]), math.radians(values["delta_max_deg"])


def setpoint_and_line(config_file: str = SCENARIO_FILE) -> tuple[float, float]:
    """The controller's setpoint (altitude of Q, m) and the kite's line length l (m).

    From the controller's parameters in the scenario file: its ``altitude_setpoint``, or the
    controller's default for its kite (``kite_params_file``, or Table 1).
    """
    import yaml

    from kite_ros.control_loop import default_setpoint
    from kite_ros.model import KiteParams, load_params

    with (config_dir() / config_file).open() as stream:
        values = yaml.safe_load(stream)["controller"]["ros__parameters"]
    path = values.get("kite_params_file") or ""
    params = load_params(path) if path else KiteParams()
    setpoint = values.get("altitude_setpoint")
    return (default_setpoint(params) if setpoint is None else float(setpoint)), params.l


def gust_start_s(config: ScenarioConfig) -> float:
    """When the gust starts (s since the start of the run): the flag or the wind file's."""
    if config.gust_start_s is not None:
        return config.gust_start_s
    import yaml

    with (config_dir() / WIND_FILE).open() as stream:
        return float(yaml.safe_load(stream)["wind"]["ros__parameters"]["t_start"])


# --- running ------------------------------------------------------------------------------------

def run(config: ScenarioConfig, log: Any = None) -> tuple[int, Path, ScenarioSummary | None]:
    """Run the scenario; return the exit code, the bag path and the bag's summary.

    Exit code 0: the run completed; 1: a node failed (its log tail is printed); 128 + signal
    number when interrupted (the bag is still finalised and summarised).
    """
    say = log or (lambda line: print(f"[kite-scenario] {line}", file=sys.stderr, flush=True))
    bag = config.bag_path()
    if bag.exists():
        say(f"error: {bag} exists already; choose another --output")
        return 1, bag, None
    bag.parent.mkdir(parents=True, exist_ok=True)
    log_dir = (config.log_dir or Path("log") / bag.name).resolve()
    lock = None
    domain_id = config.domain_id
    if domain_id is None:
        domain_id, lock = claim_domain_id()
    specs = node_specs(config, bag)
    simulator = _simulator_name(specs)  # held until _open_the_gate releases it
    specs[simulator] = replace(specs[simulator], params={**specs[simulator].params, **HELD})
    if config.composed:
        specs = {"suite": composed_spec(specs)}
    code = 0
    wall_start = time.monotonic()
    try:
        with Bringup(log_dir, domain_id, log=say) as bringup:
            bringup.stop_order = FLEET_STOP_ORDER if config.kites else STOP_ORDER
            say(f"ROS_DOMAIN_ID={domain_id} (loopback only); node logs in {log_dir}")
            try:
                _bring_up_and_fly(bringup, specs, config, say)
            except Interrupted as interruption:
                code = 128 + interruption.signum
            except NodeError as error:
                say(f"error: {error}")
                code = 1
        failed = {name: c for name, c in bringup.exit_codes.items() if c != 0}
        if failed and code == 0:
            say("error: nodes ended badly: "
                + ", ".join(f"{name} (exit code {c})" for name, c in failed.items()))
            code = 1
    finally:
        if lock is not None:
            lock.close()
    say(f"wall time {time.monotonic() - wall_start:.1f} s")
    if not (bag / "metadata.yaml").is_file():
        say(f"error: no finalised bag at {bag}")
        return code or 1, bag, None
    setpoint, line_length = setpoint_and_line()
    if config.kites:  # the first kite's summary in full, then the fleet's table
        from kite_ros.fleet import namespaces

        fleet = {ns: summarize(bag, gust_start_s(config), setpoint, line_length, ns)
                 for ns in namespaces(config.kites)}
        summary = replace(fleet["/kite1"], fleet=fleet)
    else:
        summary = summarize(bag, gust_start_s(config), setpoint, line_length)
    summary.law = config.law if config.control else None
    return code, bag, summary


def _bring_up_and_fly(bringup: Bringup, specs: dict[str, NodeSpec], config: ScenarioConfig,
                      say: Any) -> None:
    # Nothing is published before the first tick, which the simulator holds until
    # _open_the_gate releases it (HELD): every process starts at once (their imports overlap;
    # kite-suite is one, its recorder built first), the watcher is made while they start, and
    # the recorder subscribes to the others at leisure.
    for spec in specs.values():
        bringup.start(spec)
    watcher = bringup.watcher
    watcher.watch_clock()
    for name in specs:
        bringup.wait_ready(name)
    recorded = (specs["suite"].params["recorder:topics"] if "suite" in specs
                else specs["recorder"].params["topics"])
    for name, spec in specs.items():
        if name != "recorder":
            bringup.wait_subscribed("recorder", [t for t in spec.publishes if t in recorded])
    _open_the_gate(bringup, _simulator_name(specs),  # "simulator" inside kite-suite too
                   ["/clock", *(t for spec in specs.values() for t in spec.publishes)], say)
    period_ns = round(NS / RATE_HZ)
    end_ns = round(SIM_START_S * NS) + round(config.duration_s * NS) // period_ns * period_ns
    say(f"flying {config.duration_s:g} s of sim time"
        + (" at real time" if config.realtime else " as fast as lockstep allows")
        + (f", law {config.law}" + (f", r in [{config.r_range[0]:g}, {config.r_range[1]:g}] m"
                                    if config.r_range else "")
           if config.control else ", no control"))
    last_ns, last_change = -1, time.monotonic()
    next_report = time.monotonic() + 10.0
    while (watcher.clock_ns or 0) < end_ns:
        bringup.check()
        # Twenty looks a second, not one wake-up per tick (hundreds a second in lockstep, CPU
        # the loop's processes need): /clock is keep-last 1, so one take gets the newest tick.
        time.sleep(WATCH_PERIOD_S)
        for _ in range(4):  # the /clock callback, and whatever else is ready before it
            watcher.spin_once(0.0)
        now = time.monotonic()
        if watcher.clock_ns != last_ns:
            last_ns, last_change = watcher.clock_ns or 0, now
        elif now - last_change > STALL_TIMEOUT_S and last_ns < 0:
            raise NodeError(f"the simulator has not started {STALL_TIMEOUT_S:g} s after its "
                            "release (lockstep_hold false); see its log")
        elif now - last_change > STALL_TIMEOUT_S:
            raise NodeError(f"the simulation stalled at t = {_since_start(last_ns):.2f} s "
                            f"(no /clock tick for {STALL_TIMEOUT_S:g} s); see the logs")
        if now >= next_report:
            say(f"t = {_since_start(last_ns):.1f} s")
            next_report = now + 10.0
    # The simulator holds at end_time_s: nothing new is published while the recorder drains.
    idle = COMPOSED_IDLE_CPU if "suite" in specs else RECORDER_IDLE_CPU
    if not bringup.wait_idle("recorder", cpu_fraction=idle):
        say("warning: the recorder is still busy; stopping anyway")


def _simulator_name(specs: dict[str, NodeSpec]) -> str:
    return "fleet_simulator" if "fleet_simulator" in specs else "simulator"


def _open_the_gate(bringup: Bringup, simulator: str, topics: list[str], say: Any) -> None:
    """Release the simulator's hold: every node is up and the recorder subscribed to its topics.

    A wind sample or a command a node missed while its writer matched the others' readers is
    sent again while sim time stands still (the wind's repeats, the simulator's ``/clock``
    repeats), so the subscriptions the recorder holds are the one condition left. The release
    hands over the subscriptions this graph shows on ``topics`` (``lockstep_subscriptions``):
    the simulator's own graph may not show them all yet, and its first tick waits until its
    writers have matched them. A refused or unanswered release is an error; one that answered
    but did not start the run is the stall check's (:data:`STALL_TIMEOUT_S`).
    """
    seen = [f"{topic}={count}"
            for topic, count in bringup.watcher.subscription_counts(topics).items() if count]
    # The counts first: the hold's release starts the run.
    release: dict[str, Any] = {"lockstep_subscriptions": seen} if seen else {}
    release["lockstep_hold"] = False
    try:
        # The orchestrator's own checks while it waits: a node that ends, a signal.
        bringup.watcher.set_parameters(simulator, release,
                                       spin=lambda timeout: _spin_checked(bringup, timeout))
    except RuntimeError as error:
        raise NodeError(f"could not release the {simulator}'s first tick: {error}") from error
    say(f"released the {simulator}'s first tick (lockstep_hold false)")


def _spin_checked(bringup: Bringup, timeout: float) -> None:
    bringup.check()
    bringup.watcher.spin_once(timeout)


def _since_start(clock_ns: int) -> float:
    return max(0.0, clock_ns / NS - SIM_START_S)


# --- the summary --------------------------------------------------------------------------------

@dataclass
class ScenarioSummary:
    """What a scenario bag shows; times in s since the start of the run, angles in rad.

    ``q_*`` is the altitude of Q, l·sin Γ (the bridle's confluence point at the end of the
    line): the height the law holds, against ``setpoint``. ``com_*`` is the centre of mass
    (``/pose``), r sin(δ−θ) above Q, which moves with δ and θ although Q is held.
    """

    bag: Path
    size_bytes: int
    counts: dict[str, int]
    t_first: float
    t_last: float
    gust_start: float
    setpoint: float
    q_final: float | None = None
    q_final_error: float | None = None
    q_peak_error: float | None = None
    q_peak_time: float | None = None
    q_rms_error: float | None = None
    law: str | None = None
    com_before: float | None = None
    com_after: float | None = None
    com_peak_change: float | None = None
    applied_delta: tuple[float, float] | None = None
    commanded_delta: tuple[float, float] | None = None
    applied_r: tuple[float, float] | None = None
    saturated_count: int = 0
    saturated_first: float | None = None
    flags_seen: dict[str, int] = field(default_factory=dict)
    namespace: str = ""
    """The kite's namespace in a fleet (``/kite1``); empty for the single kite."""
    fleet: dict[str, ScenarioSummary] = field(default_factory=dict)
    """``--kites``: every kite's summary, by namespace."""

    def format(self) -> str:
        """The summary as the lines a person reads."""
        lines = [*([f"law: {self.law}"] if self.law else []),
                 *([f"kite: {self.namespace}"] if self.namespace else []),
                 f"bag: {self.bag} ({self.size_bytes / 1024:.1f} KiB)",
                 f"sim time recorded: {self.t_first:.2f} .. {self.t_last:.2f} s",
                 "topics:"]
        width = max((len(name) for name in self.counts), default=0)
        lines += [f"  {name:<{width}}  {count:6d}" for name, count in self.counts.items()]

        def metres(value: float | None) -> str:
            return "n/a" if value is None else f"{value:.3f} m"

        controlled = f"{self.namespace}/bridle_angle_cmd/stamped" in self.counts
        reference = (f"the setpoint {self.setpoint:.3f} m" if controlled else
                     f"the controller's setpoint {self.setpoint:.3f} m (no controller ran)")
        if self.q_final is None:
            lines.append("height of Q (l·sin Γ, the height the law holds): not recorded "
                         "(needs /joint_states)")
        else:
            lines.append(f"height of Q (l·sin Γ, the height the law holds) against {reference}: "
                         f"peak error {self.q_peak_error:+.3f} m at t = {self.q_peak_time:.2f} s, "
                         f"final error {self.q_final_error:+.3f} m ({self.q_final:.3f} m at the "
                         f"end), RMS error {self.q_rms_error:.3f} m")
        lines.append(f"altitude of the centre of mass (not what the law holds): "
                     f"{metres(self.com_before)} at the gust start (t = {self.gust_start:g} s), "
                     f"{metres(self.com_after)} at the end; largest change after the gust "
                     + ("n/a" if self.com_peak_change is None
                        else f"{self.com_peak_change:+.3f} m"))
        for what, pair in (("applied", self.applied_delta),
                           ("commanded", self.commanded_delta)):
            lines.append(f"δ {what}: " + ("not recorded" if pair is None else
                                           f"{math.degrees(pair[0]):.2f}° .. "
                                           f"{math.degrees(pair[1]):.2f}°"))
        if self.applied_r is not None and self.applied_r[0] != self.applied_r[1]:
            lines.append(f"r applied: {self.applied_r[0]:.3f} .. {self.applied_r[1]:.3f} m")
        saturated = f"{self.namespace}/saturated"
        if saturated in self.counts:
            # The first one's time needs a /saturated per stamped command (none lost).
            first = ("" if self.saturated_first is None
                     else f", first at t = {self.saturated_first:.2f} s")
            lines.append("saturation: " + (
                f"{self.saturated_count} of {self.counts[saturated]} commands saturated "
                f"({self.time_at_limit:.2f} s at a limit){first}" if self.saturated_count
                else "none"))
        if self.fleet:
            lines.append(f"the fleet, {len(self.fleet)} kites (height of Q against the setpoint):")
            lines += [f"  {ns}: RMS error " + ("n/a" if s.q_rms_error is None else
                                               f"{s.q_rms_error:.3f} m")
                      + ", final error " + ("n/a" if s.q_final_error is None else
                                            f"{s.q_final_error:+.3f} m")
                      + f", {s.counts.get(f'{ns}/joint_states', 0)} states"
                      for ns, s in self.fleet.items()]
        if self.flags_seen:
            lines.append("flight states seen: " + ", ".join(
                f"{name} ({count} samples)" for name, count in self.flags_seen.items()))
        return "\n".join(lines)


    @property
    def time_at_limit(self) -> float:
        """Sim time (s) the law spent at a limit it wanted to pass: saturated ticks × period."""
        return self.saturated_count / RATE_HZ


def compare(summaries: dict[str, ScenarioSummary]) -> str:
    """The laws' errors side by side: one column per law (the main job's last lines)."""
    rows: list[tuple[str, list[str]]] = []

    def row(label: str, values: Iterable[str]) -> None:
        rows.append((label, list(values)))

    def m(value: float | None, signed: bool = True) -> str:
        return "n/a" if value is None else (f"{value:+.3f} m" if signed else f"{value:.3f} m")

    runs = list(summaries.values())
    row("law", summaries)
    row("peak error of Q", (m(s.q_peak_error) for s in runs))
    row("final error of Q", (m(s.q_final_error) for s in runs))
    row("RMS error of Q", (m(s.q_rms_error, signed=False) for s in runs))
    row("time at a limit", (f"{s.time_at_limit:.2f} s" for s in runs))
    row("δ applied", ("n/a" if s.applied_delta is None else
                      f"{math.degrees(s.applied_delta[0]):.2f}°..{math.degrees(s.applied_delta[1]):.2f}°"
                      for s in runs))
    row("r applied", ("n/a" if s.applied_r is None else
                      f"{s.applied_r[0]:.3f}..{s.applied_r[1]:.3f} m" for s in runs))
    label_width = max(len(label) for label, _ in rows)
    widths = [max(len(values[i]) for _, values in rows) for i in range(len(runs))]
    return "\n".join(f"  {label:<{label_width}}  "
                     + "  ".join(f"{v:>{w}}" for v, w in zip(values, widths, strict=True))
                     for label, values in rows)


SUMMARY_TOPICS = ("/pose", "/joint_states", "/bridle_angle_cmd/stamped", "/saturated",
                  "/flight_state")
"""What :func:`summarize` decodes (those of them the bag has)."""
SEND_ORDERED = ("/bridle_angle_cmd/stamped", "/saturated")
"""What :func:`summarize` pairs message by message: the controller sends one of each a tick."""


def _stamp_s(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec / NS - SIM_START_S


def _joint(message: Any, name: str) -> float:
    return float(message.position[list(message.name).index(name)])


def summarize(bag: Path, gust_start: float, setpoint: float, line_length: float,
              namespace: str = "") -> ScenarioSummary:
    """Read a scenario bag back, in one pass, and sum it up.

    ``setpoint`` is the controller's (altitude of Q, m), ``line_length`` the kite's l (m): Q's
    altitude is l·sin Γ with Γ from ``/joint_states``, whose stamps give its sim time.
    """
    from kite_ros.bag_ros import decode_messages
    from kite_ros.recording import BagReader

    with BagReader(bag) as reader:
        counts = {t.name: t.message_count for t in sorted(reader.topics, key=lambda t: t.name)}
        size = reader.storage_path.stat().st_size
        # /saturated has no stamp: paired with the stamped commands in the order both were sent.
        decoded = decode_messages(reader, [namespace + t for t in SUMMARY_TOPICS
                                           if counts.get(namespace + t)],
                                  send_order=[namespace + t for t in SEND_ORDERED])
    messages = {topic[len(namespace):]: [m for _, m in pairs] for topic, pairs in decoded.items()}
    summary = ScenarioSummary(bag=bag, size_bytes=size, counts=counts, namespace=namespace,
                              t_first=math.nan,
                              t_last=math.nan, gust_start=gust_start, setpoint=setpoint)
    times: list[float] = []
    if poses := messages.get("/pose"):
        t = [_stamp_s(p.header.stamp) for p in poses]
        z = [p.pose.position.z for p in poses]
        times += [t[0], t[-1]]
        before = [h for s, h in zip(t, z) if s <= gust_start]
        if before:
            summary.com_before = before[-1]
            summary.com_after = z[-1]
            changes = [h - before[-1] for s, h in zip(t, z) if s > gust_start]
            if changes:
                summary.com_peak_change = max(changes, key=abs)
    if states := messages.get("/joint_states"):
        t = [_stamp_s(m.header.stamp) for m in states]
        errors = [line_length * math.sin(_joint(m, "line_angle")) - setpoint for m in states]
        peak = max(range(len(errors)), key=lambda i: abs(errors[i]))
        summary.q_peak_error, summary.q_peak_time = errors[peak], t[peak]
        summary.q_final_error = errors[-1]
        summary.q_final = setpoint + errors[-1]
        summary.q_rms_error = math.sqrt(sum(e * e for e in errors) / len(errors))
        if "bridle_length" in states[0].name:
            lengths = [_joint(m, "bridle_length") for m in states]
            summary.applied_r = (min(lengths), max(lengths))
        deltas = [_joint(m, "bridle_angle") for m in states]
        summary.applied_delta = (min(deltas), max(deltas))
        times += [t[0], t[-1]]
    if commands := messages.get("/bridle_angle_cmd/stamped"):
        deltas = [_joint(m, "bridle_angle") for m in commands]
        summary.commanded_delta = (min(deltas), max(deltas))
        stamps = [_stamp_s(m.header.stamp) for m in commands]
        if flags_messages := messages.get("/saturated"):
            flags = [m.data for m in flags_messages]
            summary.saturated_count = sum(flags)
            # /saturated and the stamped command go out together, one pair per tick, and are
            # both in send order.
            first = next((i for i, f in enumerate(flags) if f), None)
            if first is not None and len(flags) == len(stamps):
                summary.saturated_first = stamps[first]
    seen: dict[str, int] = {}
    for message in messages.get("/flight_state", []):
        state = json.loads(message.data)
        for name in ("stalled", "line_slack", "past_zenith", "on_ground", "wind_stale"):
            if state.get(name):
                seen[name] = seen.get(name, 0) + 1
    summary.flags_seen = seen
    if times:
        summary.t_first, summary.t_last = min(times), max(times)
    return summary


# --- command line -------------------------------------------------------------------------------

def parse_args(argv: Sequence[str] | None = None) -> ScenarioConfig:
    """The command line of ``kite-scenario``; no argument is needed."""
    parser = argparse.ArgumentParser(
        prog="kite-scenario",
        description="Fly the paper's section-6 gust with the whole node suite, record it to a "
                    "bag and summarise it.")
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION_S,
                        help="sim time to fly, s (default %(default)g)")
    parser.add_argument("--output", type=Path,
                        help="bag directory (default bags/scenario_<date>-<time>)")
    parser.add_argument("--no-control", action="store_true",
                        help="no controller: δ stays at its initial 55°")
    parser.add_argument("--law",
                        help="the controller's law: a name in kite_ros.control.LAWS or an import "
                             "path package.module:Class (default: the main job, "
                             + " beside ".join(COMPARED_LAWS) + ", two runs)")
    parser.add_argument("--law-setting", action="append", default=[], metavar="NAME=VALUE",
                        help="one of the law's own settings (repeat for more; SI units, "
                             "radians), e.g. --law nmpc --law-setting sensor_lag=0.2: the "
                             "controller's law_settings")
    parser.add_argument("--r-range", type=float, nargs=2, metavar=("MIN", "MAX"),
                        help="bridle length r free within [MIN, MAX] m (default "
                             f"{DEFAULT_R_RANGE[0]:g} {DEFAULT_R_RANGE[1]:g} for any law but "
                             "open_loop)")
    parser.add_argument("--fixed-r", action="store_true",
                        help="keep r at the kite's (no reel), whatever the law")
    parser.add_argument("--realtime", action="store_true",
                        help="no faster than the wall clock (default: as fast as it can)")
    parser.add_argument("--gust-start", type=float,
                        help="move the gust's start, s (default: the wind file's 30 s)")
    parser.add_argument("--topics", type=_topic_list,
                        help="comma-separated topics to record (default: every topic of the "
                             "suite); 'key' for " + ",".join(KEY_TOPICS))
    parser.add_argument("--kites", type=int, default=0, metavar="N",
                        help="fly N kites in /kite1 .. /kiteN: one fleet simulator, one fleet "
                             "controller (records --topics per kite; default: the key topics)")
    parser.add_argument("--turbulence", type=float, metavar="SIGMA",
                        help="with --kites and a feedback --law: instead of the gust, turbulence "
                             f"of SIGMA m/s around {TURBULENCE_MEAN:g} m/s, each kite its own "
                             "(seed k - 1)")
    parser.add_argument("--composed", action="store_true",
                        help="every node in one process (kite-suite, one executor) instead of "
                             "one process each")
    parser.add_argument("--domain-id", type=int,
                        help="ROS_DOMAIN_ID (default: a free one, claimed with a lock file)")
    parser.add_argument("--log-dir", type=Path,
                        help="node logs (default log/<bag name>/)")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0):
        parser.error(f"--duration must be positive, got {args.duration}")
    if args.gust_start is not None and not 0 <= args.gust_start < 1e6:
        parser.error(f"--gust-start must be in [0, 1e6) s, got {args.gust_start}")
    if args.kites and not 1 <= args.kites <= 1000:
        parser.error(f"--kites must be within [1, 1000], got {args.kites}")
    if args.kites and (args.no_control or args.composed):
        parser.error("--kites needs the controller (lockstep) and separate processes: drop "
                     + ("--no-control" if args.no_control else "--composed"))
    if args.turbulence is not None and (not args.kites or not 0 < args.turbulence <= 5):
        parser.error("--turbulence needs --kites and SIGMA in (0, 5] m/s")
    if args.turbulence is not None and args.law in (None, "open_loop"):
        # Below about 7 m/s the open loop finds no δ for the setpoint: a kite whose first tick
        # is there has no command to answer with, and lockstep would wait for it for ever.
        parser.error("--turbulence needs a feedback --law (lqr, pid, ...): the open loop "
                     "cannot command below about 7 m/s")
    if args.no_control and args.law:
        parser.error("--law needs a controller: drop --no-control")
    if args.law_setting and not args.law:
        parser.error("--law-setting needs --law (the main job flies two laws)")
    law = args.law or COMPARED_LAWS[0]
    if args.law:
        from kite_ros.control import ActuatorLimits, make_law
        from kite_ros.control_loop import parse_law_settings
        from kite_ros.model import KiteParams

        try:  # a bad name, path or setting: said now, not after the nodes are up
            make_law(args.law, KiteParams(), ActuatorLimits(motor_range(), DEFAULT_R_RANGE),
                     setpoint_and_line()[0], 1.0 / RATE_HZ,
                     settings=dict(parse_law_settings(", ".join(args.law_setting))))
        except ValueError as error:
            parser.error(str(error))
    r_range = None
    if args.r_range is not None:
        r_range = (float(args.r_range[0]), float(args.r_range[1]))
        if not 0 < r_range[0] <= 1.0 <= r_range[1] or not r_range[0] < r_range[1]:
            parser.error(f"--r-range must hold the kite's r = 1 m, MIN < MAX, got {r_range}")
    elif law != "open_loop":
        r_range = DEFAULT_R_RANGE
    if args.fixed_r or args.kites:  # a fleet flies the bridle motor only
        r_range = None
    topics = args.topics or (KEY_TOPICS if args.kites else ALL_TOPICS)
    if args.no_control:
        topics = tuple(t for t in topics if t not in CONTROLLER_TOPICS)
    return ScenarioConfig(duration_s=args.duration, output=args.output,
                          control=not args.no_control, law=law,
                          law_settings=tuple(args.law_setting), r_range=r_range,
                          compare=not args.law and not args.no_control,
                          fixed_r=bool(args.fixed_r or args.kites), realtime=args.realtime,
                          gust_start_s=args.gust_start, topics=topics,
                          domain_id=args.domain_id, log_dir=args.log_dir,
                          composed=args.composed, kites=args.kites,
                          turbulence=args.turbulence)


def _topic_list(text: str) -> tuple[str, ...]:
    if text == "key":
        return KEY_TOPICS
    topics = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [t for t in topics if t not in ALL_TOPICS]
    if unknown or not topics:
        raise argparse.ArgumentTypeError(
            f"not a topic of the suite: {', '.join(unknown) or text!r} "
            f"(known: {', '.join(ALL_TOPICS)})")
    return topics


def main(argv: Iterable[str] | None = None) -> int:
    """Entry point of ``kite-scenario``."""
    config = parse_args(None if argv is None else list(argv))
    if not config.compare:
        code, _bag, summary = run(config)
        if summary is not None:
            print(summary.format(), flush=True)
        return code
    # The main job: the same gust with each law, one bag each, then side by side.
    base = config.bag_path()
    outputs = {law: base.with_name(f"{base.name}_{law}") for law in COMPARED_LAWS}
    taken = [str(path) for path in (base, *outputs.values()) if path.exists()]
    if taken:  # refuse before flying anything, not after the first run
        print(f"[kite-scenario] error: {', '.join(taken)} exists already; choose another "
              f"--output", file=sys.stderr, flush=True)
        return 1
    summaries: dict[str, ScenarioSummary] = {}
    code = 0
    for law in COMPARED_LAWS:
        r_range = DEFAULT_R_RANGE if law != "open_loop" and not config.fixed_r else None
        one = replace(config, law=law, r_range=r_range, output=outputs[law],
                      log_dir=None if config.log_dir is None else config.log_dir / law)
        code, _bag, summary = run(one)
        if summary is not None:
            print(summary.format(), flush=True)
            summaries[law] = summary
        if code != 0:
            return code
    print("the laws side by side (height of Q, l·sin Γ, against the setpoint):")
    print(compare(summaries), flush=True)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
