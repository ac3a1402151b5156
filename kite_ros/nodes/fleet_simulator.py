"""The fleet simulator node: N kites, each in its namespace, integrated by one batch RK4.

- A shell over :class:`kite_ros.fleet.FleetSimulation` (N
  :class:`~kite_ros.simulation.KiteSimulation` stepped together on numpy arrays), paced by one
  :class:`kite_ros.lockstep.Pacer` (wall or sim clock, ``end_time_s``, lockstep: each period
  waits for every kite's stamped command; its plans carried out by
  :class:`kite_ros.nodes.paced.PacedNode`); messages :mod:`kite_ros.nodes.flight_msgs`.
- Kite k's topics are a single simulator's under ``/kite<k>`` (:data:`TOPICS`); ``/clock`` is
  the fleet's. The bridle motor only: no reel, winch or sensor model (r and l stay the kite's).
- The wind is the fleet's own: each kite's profile (:mod:`kite_ros.wind`, the wind node's
  parameters) sampled at each tick, published on ``/kite<k>/wind`` (through the anemometer) and
  ``wind/true``, and flown for the period after it, as a lockstep simulator flies a wind node's
  sample of the tick. ``wind_per_kite``: per-kite seeds, :func:`kite_ros.fleet.kite_winds`.
- Frame ``world`` (ENU, x downwind, z up) per kite; SI units, radians. ``kite-fleet-simulator
  --help`` lists the parameters; bad commands are dropped with a logged reason.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from kite_ros import wind
from kite_ros.actuator import MotorParams
from kite_ros.fleet import MAX_KITES, FleetSimulation, kite_winds, namespaces
from kite_ros.lockstep import Pacer, Period, stamp_ns
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes import simulator
from kite_ros.nodes import wind as wind_node
from kite_ros.nodes.common import (
    InputCheck,
    Param,
    ParameterError,
    Topic,
    bind_parameters,
    clock_writer_qos,
    declare_parameters,
    field_parameters,
    heard,
    run_node,
    topic_qos,
    unmatched_subscriptions,
)
from kite_ros.nodes.flight_msgs import FRAME_ID, STATE_TOPICS, TELEMETRY, StateMessages
from kite_ros.nodes.paced import PacedNode
from kite_ros.simulation import KiteSimulation
from kite_ros.simulator_config import (
    SimulatorConfig,
    build_config,
    describe,
    make_simulation,
    stamped_command,
)

SHARED = ("kite_params_file", "initial_delta_deg", "initial_state", "wind_speed", "physics_dt",
          "publish_rate_hz", "marker_rate_hz", "telemetry_rate_hz", "clock_mode",
          "real_time_factor", "sim_start_time_s", "end_time_s", "lockstep", "lockstep_hold",
          "lockstep_subscriptions", "lockstep_recorder", "lockstep_start_delay_s",
          "lockstep_timeout_s",
          *field_parameters(MotorParams))
"""The simulator's parameters a fleet takes, the same for every kite."""
WIND_SHARED = tuple(name for name in wind_node.PARAMETERS if name not in ("rate_hz", "start_time"))
"""The wind node's parameters a fleet takes (sampled once a tick, from the fleet's start)."""
QUIET_PUB = PublisherEventCallbacks(use_default_callbacks=False)
QUIET_SUB = SubscriptionEventCallbacks(use_default_callbacks=False)
"""No QoS-event handlers on the per-kite endpoints: rclpy's defaults (an incompatible-QoS
warning) add one waitable per endpoint to every wait of the executor, which at 20 kites cost
more than the kites' physics (profiled)."""

PARAMETERS: dict[str, Param] = {
    "kites": Param(3, "number of kites, in namespaces /kite1 … /kite<kites>", "",
                   (1, MAX_KITES), read_only=True),
    **{name: simulator.PARAMETERS[name] for name in SHARED},
    "wind_speed": Param(
        7.0, "wind of the initial equilibrium (the wind profile gives the wind flown)", "m/s",
        WIND_RANGE, read_only=True),
    **{name: wind_node.PARAMETERS[name] for name in WIND_SHARED},
    "wind_per_kite": Param(
        False, "per-kite wind: kite k's seed (turbulence) and noise_seed are seed + k - 1 and "
        "noise_seed + k - 1; false: one wind field, the same for every kite", read_only=True),
}

TOPICS: dict[str, Topic] = {
    **{f"/kite<k>/{name}": topic for name, topic in simulator.TOPICS.items()
       if name in STATE_TOPICS},
    "/kite<k>/wind": Topic("publishes", Vector3Stamped,
                           "kite k's anemometer at each tick, x = W0 + noise; flown until the "
                           "next tick", "m/s"),
    "/kite<k>/wind/true": Topic("publishes", Vector3Stamped, "kite k's noise-free W0", "m/s"),
    "/clock": simulator.TOPICS["/clock"],
    "/kite<k>/bridle_angle_cmd": Topic(
        "subscribes", Float64, "the motor's command δ, held (not in lockstep: the stamped "
        "command carries the same δ)", "rad", when="lockstep: false"),
    "/kite<k>/bridle_angle_cmd/stamped": Topic(
        "subscribes", JointState,
        "joint bridle_angle; its stamp answers a lockstep tick (the fleet flies on once every "
        "kite's answer is in)", "rad"),
    "~/reset": Topic("serves", Trigger, "fly every kite again from the initial state"),
}


@dataclass(frozen=True)
class FleetConfig:
    """What the fleet simulator runs on: one kite's configuration, the fleet's and the wind's."""

    kites: int
    sim: SimulatorConfig
    wind: wind_node.WindConfig
    wind_per_kite: bool


SIMULATOR_DEFAULTS = {name: None if isinstance(p.default, Parameter.Type) else p.default
                      for name, p in simulator.PARAMETERS.items()}
"""A single simulator's defaults, for the parameters a fleet does not take."""


def build_fleet_config(values: Mapping[str, Any]) -> FleetConfig:
    """The fleet's configuration; ``ValueError`` names the offending parameter."""
    kites = int(values["kites"])
    namespaces(kites)
    # Lockstep waits for commands only: the fleet samples the wind itself, at the tick.
    sim = build_config({**SIMULATOR_DEFAULTS, **{name: values[name] for name in SHARED},
                        "lockstep_wind_period_s": 0.0, "wind_timeout_s": 0.0})
    return FleetConfig(kites, sim, wind_node.build_config(values), bool(values["wind_per_kite"]))


class _Kite:
    """One kite's topics: publishers by topic name, its wind, its last answer."""

    def __init__(self, node: FleetSimulatorNode, ns: str, profile: wind.WindProfile,
                 anemometer: wind.Anemometer, index: int) -> None:
        qos = topic_qos()
        self.ns = ns
        self.profile, self.anemometer = profile, anemometer
        quiet = QUIET_PUB
        self.pubs = {name: node.create_publisher(kind, f"{ns}/{name}", qos, event_callbacks=quiet)
                     for name, kind in STATE_TOPICS.items() if not name.startswith("/")}
        self.wind_pub = node.create_publisher(Vector3Stamped, f"{ns}/wind", qos,
                                              event_callbacks=quiet)
        self.true_pub = node.create_publisher(Vector3Stamped, f"{ns}/wind/true", qos,
                                              event_callbacks=quiet)
        self.messages = StateMessages(node.config.sim.kite)  # refilled each period
        self.answer_ns = -1
        self.wind = (Vector3Stamped(), Vector3Stamped())  # true, measured: refilled each tick
        self.wind_sent = False  # a tick's wind went out: a repeat of the tick sends it again
        for message in self.wind:
            message.header.frame_id = FRAME_ID
        self.cmd_check = node.delta_check(f"{ns}/bridle_angle_cmd")
        self.stamped_check = node.delta_check(f"{ns}/bridle_angle_cmd/stamped")
        quiet_sub = QUIET_SUB
        if not node.config.sim.pacer.lockstep:  # in lockstep the stamped one carries the same δ
            node.create_subscription(Float64, f"{ns}/bridle_angle_cmd",
                                     lambda m: node.on_command(index, m), qos,
                                     event_callbacks=quiet_sub)
        self.stamped_sub = node.create_subscription(
            JointState, f"{ns}/bridle_angle_cmd/stamped",
            lambda m: node.on_stamped_command(index, m), qos, event_callbacks=quiet_sub)


class FleetSimulatorNode(PacedNode):
    """Integrates the fleet and publishes each kite's state; see the module docstring."""

    NODE_NAME = "fleet_simulator"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self.config = c = bind_parameters(self, build_fleet_config, self._apply)
        try:
            self.fleet = FleetSimulation([make_simulation(c.sim) for _ in range(c.kites)])
        except ValueError as error:
            raise ParameterError(f"invalid parameter: {error}") from None
        self._pacer = Pacer(c.sim.pacer, time.monotonic(), self.get_clock().now().nanoseconds)
        self._t0_ns = self._pacer.tick_ns  # profile time 0: the initial state
        winds = kite_winds(c.wind.profile, c.wind.noise_std, c.wind.noise_seed, c.kites,
                           c.wind_per_kite)
        self._kites = [_Kite(self, ns, profile, anemometer, i) for i, (ns, (profile, anemometer))
                       in enumerate(zip(namespaces(c.kites), winds, strict=True))]
        self._tick_winds = [c.sim.pacer.wind_speed] * c.kites
        self._answered_ns = -1
        if c.sim.pacer.clock_mode == "sim":
            self._clock_pub = self.create_publisher(Clock, "/clock", clock_writer_qos())
        self._subscribe_recorder()
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._timer = self.create_timer(c.sim.pacer.timer_period_s, self._on_timer)
        if self._pacer.started:
            self._publish(0, self._pacer.tick_ns)
        self.get_logger().info(f"{c.kites} kites ({self._kites[0].ns} … {self._kites[-1].ns}), "
                               f"wind {c.wind.profile}"
                               + (" per kite" if c.wind_per_kite else " for all") + "; "
                               + describe(c.sim, self.fleet.kites[0].snapshot()))

    def delta_check(self, topic: str) -> InputCheck:
        """The range check of a bridle command topic."""
        m = self.config.sim.motor
        return InputCheck(self, topic, {"data": (m.delta_min, m.delta_max),
                                        "position": (m.delta_min, m.delta_max)})

    def _apply(self, config: FleetConfig) -> None:
        self.config = config
        for sim in self.fleet.kites:
            sim.set_motor_params(config.sim.motor)
        for kite in self._kites:
            kite.cmd_check = self.delta_check(f"{kite.ns}/bridle_angle_cmd")
            kite.stamped_check = self.delta_check(f"{kite.ns}/bridle_angle_cmd/stamped")
        self.get_logger().info("parameters updated")
        self._carry_out(self._pacer.reconfigure(config.sim.pacer, time.monotonic()))

    # Inputs --------------------------------------------------------------------------------

    def _on_timer(self) -> None:
        # Lockstep starts once every kite's controller publishes and reads its wind, and every
        # subscriber in the graph is matched.
        if self._pacer.started:
            self._carry_out(self._pacer.on_timer(time.monotonic()))
            return
        answerers = (min(
            min(k.stamped_sub.get_publisher_count(), k.wind_pub.get_subscription_count())
            for k in self._kites), 0, self._recorders())
        writers = [w for k in self._kites for w in (*k.pubs.values(), k.wind_pub, k.true_pub)]
        writers += [self._clock_pub] if self._clock_pub is not None else []
        self._carry_out(self._pacer.on_timer(time.monotonic(), answerers,
                                             partial(unmatched_subscriptions, self, writers)))

    def on_command(self, index: int, message: Float64) -> None:
        """A plain bridle command for kite ``index`` (0-based)."""
        if self._kites[index].cmd_check.accept({"data": message.data}):
            self.fleet.kites[index].motor.set_command(message.data)

    def on_stamped_command(self, index: int, message: JointState) -> None:
        """Kite ``index``'s stamped command: it answers the ticks up to its stamp, for that kite."""
        kite = self._kites[index]
        try:
            delta = stamped_command(list(message.name), message.position, False).delta
        except ValueError as error:
            kite.stamped_check.refuse(str(error))
            return
        if not kite.stamped_check.accept({"position": delta}):
            return
        self.fleet.kites[index].motor.set_command(delta)
        kite.answer_ns = max(kite.answer_ns, stamp_ns(message.header.stamp))
        answered = min(k.answer_ns for k in self._kites)
        if answered > self._answered_ns:  # the fleet's answer: the last kite's
            self._answered_ns = answered
            self._carry_out(self._pacer.on_command(answered, time.monotonic()))

    def _on_reset(self, _request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        frozen = [k.ns for k, sim in zip(self._kites, self.fleet.kites, strict=True)
                  if sim.frozen]
        for sim in self.fleet.kites:
            sim.restart()
        self._restarted()
        response.success = True
        response.message = (f"reset {len(self._kites)} kites to the initial state at t = "
                            f"{self.fleet.kites[0].t:.3f} s"
                            + (f" ({', '.join(frozen)} were frozen)" if frozen else ""))
        self.get_logger().info(response.message)
        return response

    # Outputs: what the pacer says ----------------------------------------------------------

    def _simulations(self) -> list[tuple[str, KiteSimulation]]:
        return [(kite.ns, sim) for kite, sim in zip(self._kites, self.fleet.kites,
                                                    strict=True)]

    def _advance(self, _period: Period) -> None:
        self.fleet.advance(self.config.sim.steps_per_publish, self._tick_winds)

    def _command_safe(self) -> None:
        for sim in self.fleet.kites:
            sim.motor.set_command(self.config.sim.safe_delta)

    def _repeat_tick(self) -> None:
        for kite in self._kites:  # the tick's winds again too, for a late subscriber
            if kite.wind_sent:
                kite.true_pub.publish(kite.wind[0])
                kite.wind_pub.publish(kite.wind[1])
        super()._repeat_tick()

    def _publish(self, index: int, ns: int, wind_stale: bool = False,
                 command_stale: bool = False, waiting_for: tuple[str, ...] = ()) -> None:
        """Every kite's state at stamp ``ns``, and its wind for the period from it.

        A topic nobody subscribes to is not published (nor its message filled): with N kites
        that is most of them, and each ``publish()`` costs about 50 µs whether heard or not.
        """
        stamp = Time(nanoseconds=ns).to_msg()
        c = self.config
        t = max((ns - self._t0_ns) * 1e-9, 0.0)  # profile time, as the wind node reckons it
        everything = self._telemetry(index, c.sim.telemetry_every, waiting_for)
        markers = index % c.sim.marker_every == 0
        for i, (kite, sim) in enumerate(zip(self._kites, self.fleet.kites, strict=True)):
            true_speed = float(kite.profile(t))
            self._tick_winds[i] = measured = kite.anemometer.measure(true_speed)
            kite.wind_sent = True
            for publisher, message, speed in zip((kite.true_pub, kite.wind_pub), kite.wind,
                                                 (true_speed, measured), strict=True):
                message.header.stamp = stamp
                message.vector.x = speed
                if (everything or publisher is kite.wind_pub) and heard(publisher):
                    publisher.publish(message)
            heard_pubs = {name: pub for name, pub in kite.pubs.items() if heard(pub)}
            if not heard_pubs:
                continue
            messages = kite.messages.fill(
                sim.snapshot(), stamp, wind_stale=wind_stale, command_stale=command_stale,
                waiting_for=waiting_for, markers=markers and "markers" in heard_pubs,
                telemetry=everything and not heard_pubs.keys().isdisjoint(TELEMETRY))
            for name, message in messages.items():
                if name in heard_pubs:
                    heard_pubs[name].publish(message)
        self._publish_clock(ns)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros fleet_simulator`` / ``kite-fleet-simulator``."""
    return run_node(FleetSimulatorNode, args, PARAMETERS, TOPICS, events=True)
