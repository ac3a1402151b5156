"""The wind node: an anemometer reading of a wind profile, published as a vector in ``world``.

- Publishes ``wind`` (the measured W0 along +x, m/s, ENU) and ``wind/true`` (noise-free).
- ``profile`` is one of :data:`kite_ros.wind.PROFILES`; that profile's fields are flat
  parameters, built here from the profile dataclasses' fields and metadata.
- Profile time is the node's clock minus ``start_time``: by default from the node's start
  (wall clock) or sim time minus :data:`SIM_START_S` (``use_sim_time``); see the README, "The
  nodes' behaviour".
- While sim time stands still the last sample is sent again every :data:`REPEAT_PERIOD_S` of
  wall time, unchanged, for subscribers that matched after it.
- Sim time: published when the clock's jump passes the next period (:class:`SimTimer`, in the
  call that sets the time), not from a timer.
- ``sample_ahead`` (sim time): each call also sends the next period's sample, stamped
  one period ahead, so that a lockstep tick finds its sample already in and the controller
  answers the tick at once (one hop fewer per tick). The samples by stamp are the same.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.time import Time

from kite_ros import wind
from kite_ros.lockstep import NS, SimTimer
from kite_ros.nodes.common import (
    KiteNode,
    Param,
    Topic,
    bind_parameters,
    create_publisher,
    declare_parameters,
    heard,
    run_node,
)

FRAME_ID = "world"
REPEAT_PERIOD_S = 0.5
"""Wall time (s) after which a sample is sent again while sim time stands still."""
SIM_START_S = 1.0
"""Sim time (s) of profile time 0 by default: the simulator's ``sim_start_time_s`` default."""

_SEED = (0, 2**31 - 1)
_FIELD_TYPES = {"float": Parameter.Type.DOUBLE, "int": Parameter.Type.INTEGER,
                "str": Parameter.Type.STRING}
#: Values of the profile parameters when none is given: constant 7 m/s. The others are unset
#: (a profile's optional fields then take its own defaults).
PROFILE_DEFAULTS: dict[str, Any] = {"speed": 7.0}


def profile_field_metadata(profile: str) -> dict[str, tuple[Parameter.Type, Mapping[str, Any]]]:
    """Each field of ``profile`` (:func:`kite_ros.wind.profile_fields`): its type and metadata.

    The metadata of an optional field also holds its ``default``.
    """
    required, optional = wind.profile_fields(profile)
    if profile == "csv":
        return {wind.CSV_PATH: (Parameter.Type.STRING, wind.CSV_PATH_METADATA)}
    declared = {f.name: f for f in dataclasses.fields(wind.PROFILES[profile])}  # type: ignore[arg-type]
    result: dict[str, tuple[Parameter.Type, Mapping[str, Any]]] = {}
    for name in required + optional:
        f = declared[name]
        meta = dict(f.metadata)
        if name in optional:
            meta["default"] = f.default
        result[name] = (_FIELD_TYPES[str(f.type)], meta)
    return result


def profile_parameters() -> dict[str, Param]:
    """One parameter per profile field; a name several profiles share is one parameter.

    Its description says what it is for each profile, its range covers them all.
    """
    uses: dict[str, list[tuple[str, Parameter.Type, Mapping[str, Any]]]] = {}
    for profile in wind.PROFILES:
        for name, (kind, meta) in profile_field_metadata(profile).items():
            uses.setdefault(name, []).append((profile, kind, meta))
    table = {}
    for name, rows in uses.items():
        kinds = {kind for _, kind, _ in rows}
        units = {meta["unit"] for _, _, meta in rows}
        assert len(kinds) == 1 and len(units) == 1, f"profiles disagree on {name}"
        by_description: dict[str, list[str]] = {}
        for profile, _, meta in rows:
            text = meta["description"]
            if "default" in meta:
                text += f" (unset: {meta['default']})"
            by_description.setdefault(text, []).append(profile)
        description = "; ".join(f"{', '.join(profiles)}: {text}"
                                for text, profiles in by_description.items())
        bounds = [meta["range"] for _, _, meta in rows if meta["range"] is not None]
        table[name] = Param(
            PROFILE_DEFAULTS.get(name, kinds.pop()), description, units.pop(),
            (min(b[0] for b in bounds), max(b[1] for b in bounds)) if bounds else None)
    return table


PARAMETERS: dict[str, Param] = {
    "profile": Param("constant", f"wind profile: {' | '.join(wind.PROFILES)}"),
    **profile_parameters(),
    "rate_hz": Param(20.0, "publish rate", "Hz", (0.1, 1000.0)),
    "noise_std": Param(0.0, "anemometer noise standard deviation", "m/s", (0.0, 10.0)),
    "noise_seed": Param(0, "anemometer noise seed", "", _SEED),
    "start_time": Param(
        Parameter.Type.DOUBLE,
        "the clock time of profile time 0 (s since the epoch on the wall clock, sim s with "
        "use_sim_time), so that a restarted node continues the profile; unset: the node's start "
        "(wall clock), the simulator's sim_start_time_s default, 1 s (use_sim_time)", "s",
        (0.0, 1.0e10), read_only=True),
    "sample_ahead": Param(
        False, "use_sim_time: also send the next sample (stamped now + 1/rate_hz) at each call, "
        "so that a lockstep tick (the simulator's publish period equal to 1/rate_hz) finds it "
        "already in; false: each sample at its own stamp", read_only=True),
}

TOPICS: dict[str, Topic] = {
    "wind": Topic("publishes", Vector3Stamped,
                  "the anemometer: x = W0 + noise, y = z = 0, frame world", "m/s"),
    "wind/true": Topic("publishes", Vector3Stamped, "the noise-free W0, for analysis", "m/s"),
}


@dataclass(frozen=True)
class WindConfig:
    """What the node runs on, built from its parameters by :func:`build_config`."""

    profile: wind.WindProfile
    rate_hz: float
    noise_std: float
    noise_seed: int


def build_config(values: Mapping[str, Any]) -> WindConfig:
    """Build the node's configuration from its parameter values; ValueError names a bad one."""
    name = values.get("profile", "constant")
    if name not in wind.PROFILES:
        raise ValueError(f"profile must be one of {', '.join(wind.PROFILES)}, got {name!r}")
    required, optional = wind.profile_fields(name)
    fields = {key: values[key] for key in required + optional if values.get(key) is not None}
    profile = wind.profile_from_dict({"profile": name, **fields})
    rate_hz = float(values.get("rate_hz", 20.0))
    if not 0.0 < rate_hz <= 1000.0:  # also refuses NaN
        raise ValueError(f"rate_hz must be in (0, 1000] Hz, got {rate_hz}")
    wind.Anemometer(values.get("noise_std", 0.0), values.get("noise_seed", 0))  # validates
    return WindConfig(profile, rate_hz, float(values.get("noise_std", 0.0)),
                      int(values.get("noise_seed", 0)))


class WindNode(KiteNode):
    """Publishes the anemometer reading and the true wind of the configured profile."""

    NODE_NAME = "wind"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._config = bind_parameters(self, build_config, self._apply)
        self._anemometer = wind.Anemometer(self._config.noise_std, self._config.noise_seed)
        self._measured = create_publisher(self, TOPICS, "wind")
        self._true = create_publisher(self, TOPICS, "wind/true")
        sim_time = self.get_parameter("use_sim_time").value
        start = self.get_parameter_or("start_time").value
        clock_type = self.get_clock().clock_type
        # The profile's time 0 on the node's clock; a restarted node with it continues.
        self._t0 = (Time(seconds=start, clock_type=clock_type) if start is not None
                    else Time(seconds=SIM_START_S, clock_type=clock_type) if sim_time
                    else self.get_clock().now())
        self._timer: Any = None
        self._sim_timer: SimTimer | None = None
        if sim_time:
            # Sim time: published from the clock's jump, in the call that sets it. The
            # EventsExecutor's ROS-time timer fired 1-5 ms after the tick, and once not at all
            # (a lockstep run stalled waiting for that tick's sample).
            self._sim_timer = SimTimer(self.now_ns(), round(NS / self._config.rate_hz))
            self._jump = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None),
                post_callback=self._on_clock)
        else:
            self._timer = self.create_timer(1.0 / self._config.rate_hz, self._publish)
        self._t0_ns = self._t0.nanoseconds
        self._last: list[tuple[Any, Vector3Stamped]] = []
        # Refilled for each sample (publish copies it): this sample's and the one ahead's, each
        # (measured, true). Stamps in ns, plain ints: rclpy's Time arithmetic cost ~40 µs a tick.
        self._messages = [(self._message(), self._message()) for _ in range(2)]
        self._ahead = bool(sim_time and self.get_parameter("sample_ahead").value)
        self._sent_ns = -1  # the newest stamp sent
        self._last_wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_sent = self._last_wall.now()
        if sim_time:
            self.create_timer(REPEAT_PERIOD_S / 2, self._repeat_while_clock_stands,
                              clock=self._last_wall)
        self.get_logger().info(
            f"publishing {self._config.profile} on {self._measured.topic_name} at "
            f"{self._config.rate_hz:g} Hz, noise {self._config.noise_std:g} m/s"
            f"{', sim time' if sim_time else ''}")

    def _apply(self, config: WindConfig) -> None:
        if (config.noise_std, config.noise_seed) != (self._config.noise_std,
                                                     self._config.noise_seed):
            self._anemometer = wind.Anemometer(config.noise_std, config.noise_seed)
        if config.rate_hz != self._config.rate_hz:
            if self._sim_timer is not None:
                self._sim_timer = SimTimer(self.now_ns(), round(NS / config.rate_hz))
            else:
                self.destroy_timer(self._timer)
                self._timer = self.create_timer(1.0 / config.rate_hz, self._publish)
        self._config = config
        self.get_logger().info(f"now publishing {config.profile} at {config.rate_hz:g} Hz, "
                               f"noise {config.noise_std:g} m/s")

    @staticmethod
    def _message() -> Vector3Stamped:
        message = Vector3Stamped()
        message.header.frame_id = FRAME_ID
        return message

    def _on_clock(self, _jump: Any) -> None:
        """Sim time moved: publish if the rate's period came (:class:`SimTimer`)."""
        assert self._sim_timer is not None
        now_ns = self.now_ns()
        if self._sim_timer.due(now_ns):
            self._publish_at(now_ns)

    def _publish(self) -> None:
        """The wall-clock timer's: the sample of now."""
        self._publish_at(self.now_ns())

    def _publish_at(self, now_ns: int) -> None:
        """The sample of clock time ``now_ns`` (ns) and, with ``sample_ahead``, the next one."""
        if now_ns == 0:  # sim time before the first /clock message
            return
        stamps = [now_ns] if now_ns > self._sent_ns else []
        if self._ahead:
            stamps.append(now_ns + round(1e9 / self._config.rate_hz))
        self._last = []
        for stamp_ns, messages in zip(stamps, self._messages):
            # Before time 0 the profile's start holds.
            t = max((stamp_ns - self._t0_ns) * 1e-9, 0.0)
            true_speed = self._config.profile(t)
            stamp = Time(nanoseconds=stamp_ns).to_msg()
            # The measured sample first: a lockstep tick waits for it.
            for publisher, message, speed in (
                    (self._measured, messages[0], self._anemometer.measure(true_speed)),
                    (self._true, messages[1], true_speed)):
                message.header.stamp = stamp
                message.vector.x = speed
                if heard(publisher):  # kept for the repeats all the same, for a late one
                    publisher.publish(message)
                self._last.append((publisher, message))
            self._sent_ns = stamp_ns
        self._last_sent = self._last_wall.now()

    def _repeat_while_clock_stands(self) -> None:
        if not self._last:
            return
        if (self._last_wall.now() - self._last_sent).nanoseconds < REPEAT_PERIOD_S * 1e9:
            return
        for publisher, message in self._last:
            publisher.publish(message)
        self._last_sent = self._last_wall.now()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run kite_ros wind`` / ``kite-wind``."""
    return run_node(WindNode, args, PARAMETERS, TOPICS, events=True)
