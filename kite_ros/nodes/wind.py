"""The wind node: an anemometer reading of a wind profile, published as a vector in ``world``.

Topics (relative, so ``-r __ns:=/kite2`` moves them)
    ``wind`` (geometry_msgs/Vector3Stamped, m/s, frame ``world``): the measured wind, x = W0 plus
    sensor noise, y = z = 0 (the wind blows along +x, ENU).
    ``wind/true`` (same type): the noise-free W0, for analysis.

The profile is evaluated at the time since the node started; with ``use_sim_time`` (read at
start-up) the clock is ``/clock``, the profile time runs from the first clock reading and
``rate_hz`` counts in sim time. Parameters: ``profile`` (one of
:data:`kite_ros.wind.PROFILES`) and that profile's fields as flat parameters (see
:func:`kite_ros.wind.profile_fields`; unset optional ones take the profile's defaults),
``rate_hz``, ``noise_std``, ``noise_seed``. With no parameters: constant 7 m/s at 20 Hz.
Values are checked at start-up (a bad one ends the node with a message naming it) and on every
``set_parameters`` (a bad one is refused; a good one takes effect at the next sample, the profile
time keeping its origin).

Under sim time a sample is published once per ``rate_hz`` period of *sim* time, so while the
clock stands still (a simulator in lockstep waiting for an answer) nothing new goes out, and a
subscriber whose match came just after the last sample would wait for ever. So while sim time
stands still the last sample is sent again, unchanged (same stamp, same noise), every
:data:`REPEAT_PERIOD_S` of wall time: a late subscriber gets it, others see a duplicate stamp.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time

from kite_ros import wind
from kite_ros.nodes.common import Param, bind_parameters, declare_parameters, run_node, topic_qos

FRAME_ID = "world"
REPEAT_PERIOD_S = 0.5
"""Wall time (s) after which a sample is sent again while sim time stands still."""

_SPEED = (0.0, wind.MAX_SPEED)
_TIME = (0.0, wind.MAX_TIME)
_SEED = (0, 2**31 - 1)

PARAMETERS: dict[str, Param] = {
    "profile": Param("constant", f"wind profile: {' | '.join(wind.PROFILES)}"),
    "speed": Param(7.0, "constant: wind speed", "m/s", _SPEED),
    "before": Param(Parameter.Type.DOUBLE, "step: speed before the step", "m/s", _SPEED),
    "after": Param(Parameter.Type.DOUBLE, "step: speed after the step", "m/s", _SPEED),
    "t_step": Param(Parameter.Type.DOUBLE, "step: time of the step", "s", _TIME),
    "start": Param(Parameter.Type.DOUBLE, "ramp: initial speed", "m/s", _SPEED),
    "end": Param(Parameter.Type.DOUBLE, "ramp: final speed", "m/s", _SPEED),
    "t_start": Param(Parameter.Type.DOUBLE, "ramp, gust: start time", "s", _TIME),
    "duration": Param(
        Parameter.Type.DOUBLE, "ramp: rise time; gust: length; turbulence: synthesis period", "s",
        _TIME),
    "base": Param(Parameter.Type.DOUBLE, "gust: speed outside the gust", "m/s", _SPEED),
    "amplitude": Param(
        Parameter.Type.DOUBLE, "gust: peak increment; sinusoid: half peak-to-peak", "m/s",
        (-wind.MAX_SPEED, wind.MAX_SPEED)),
    "mean": Param(Parameter.Type.DOUBLE, "sinusoid, turbulence: mean speed", "m/s", _SPEED),
    "period": Param(Parameter.Type.DOUBLE, "sinusoid: period", "s", _TIME),
    "phase": Param(
        Parameter.Type.DOUBLE, "sinusoid: phase at t = 0", "rad", (-2.0 * math.pi, 2.0 * math.pi)),
    "intensity": Param(
        Parameter.Type.DOUBLE, "turbulence: sigma_u, std of the gust velocity", "m/s", _SPEED),
    "length_scale": Param(Parameter.Type.DOUBLE, "turbulence: scale length L_u", "m", (0.0, 1.0e5)),
    "spectrum": Param(Parameter.Type.STRING, f"turbulence: {' | '.join(wind.SPECTRA)}"),
    "seed": Param(Parameter.Type.INTEGER, "turbulence: seed of the random phases", "", _SEED),
    "f_max": Param(
        Parameter.Type.DOUBLE, "turbulence: highest synthesised frequency", "Hz", (0.0, 1000.0)),
    "csv_path": Param(Parameter.Type.STRING, "csv: file with columns t [s], speed [m/s]"),
    "rate_hz": Param(20.0, "publish rate", "Hz", (0.1, 1000.0)),
    "noise_std": Param(0.0, "anemometer noise standard deviation", "m/s", (0.0, 10.0)),
    "noise_seed": Param(0, "anemometer noise seed", "", _SEED),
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


class WindNode(Node):
    """Publishes the anemometer reading and the true wind of the configured profile."""

    NODE_NAME = "wind"

    def __init__(self) -> None:
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self._config = bind_parameters(self, build_config, self._apply)
        self._anemometer = wind.Anemometer(self._config.noise_std, self._config.noise_seed)
        self._measured = self.create_publisher(Vector3Stamped, "wind", topic_qos())
        self._true = self.create_publisher(Vector3Stamped, "wind/true", topic_qos())
        sim_time = self.get_parameter("use_sim_time").value
        # Wall time starts now; sim time at the first /clock reading the timer sees.
        self._t0: Time | None = None if sim_time else self.get_clock().now()
        self._timer = self.create_timer(1.0 / self._config.rate_hz, self._publish)
        self._last: list[tuple[Any, Vector3Stamped]] = []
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
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / config.rate_hz, self._publish)
        self._config = config
        self.get_logger().info(f"now publishing {config.profile} at {config.rate_hz:g} Hz, "
                               f"noise {config.noise_std:g} m/s")

    def _publish(self) -> None:
        now = self.get_clock().now()
        if self._t0 is None:
            if now.nanoseconds == 0:  # sim time before the first /clock message
                return
            self._t0 = now
        t = (now - self._t0).nanoseconds * 1e-9
        true_speed = self._config.profile(t)
        stamp = now.to_msg()
        self._last = []
        for publisher, speed in ((self._true, true_speed),
                                 (self._measured, self._anemometer.measure(true_speed))):
            message = Vector3Stamped()
            message.header.stamp = stamp
            message.header.frame_id = FRAME_ID
            message.vector.x = speed
            publisher.publish(message)
            self._last.append((publisher, message))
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
    return run_node(WindNode, args)
