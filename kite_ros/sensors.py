"""The simulator's state sensors: seeded Gaussian noise and a whole-period latency. No ROS.

- Noise on Γ, Γ̇, θ, θ̇ (rad, rad/s), zero mean, drawn in order from one seeded generator:
  deterministic for a seed, so lockstep stays reproducible.
- Latency in whole publish periods; the centre-of-mass altitude (m) is delayed, not noisy.
- :class:`SensorParams` holds the simulator's ``sensor_*`` parameters (each field names its
  parameter: :func:`kite_ros.parameter_fields.parameter`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from kite_ros.parameter_fields import parameter
from kite_ros.simulation import FlightSnapshot

__all__ = ["SensorModel", "SensorParams"]


@dataclass(frozen=True)
class SensorParams:
    """σ of the noise on Γ, Γ̇, θ, θ̇ (rad, rad/s), the noise seed and the latency (s)."""

    noise_line_angle: float = parameter(
        0.0, "sensor_noise_line_angle", "σ of the Gaussian noise on Γ (joint_states, line_angle)",
        "rad", (0.0, 1.0))
    noise_line_angle_rate: float = parameter(
        0.0, "sensor_noise_line_angle_rate", "σ of the noise on Γ̇ (joint_states)", "rad/s",
        (0.0, 10.0))
    noise_pitch: float = parameter(
        0.0, "sensor_noise_pitch", "σ of the noise on θ (joint_states)", "rad", (0.0, 1.0))
    noise_pitch_rate: float = parameter(
        0.0, "sensor_noise_pitch_rate", "σ of the noise on θ̇ (joint_states)", "rad/s",
        (0.0, 10.0))
    seed: int = parameter(0, "sensor_seed", "seed of the sensor noise", "", (0, 2**31 - 1))
    latency_s: float = parameter(
        0.0, "sensor_latency_s",
        "latency of joint_states, line_angle and altitude (rounded to whole publish periods)",
        "s", (0.0, 10.0))

    @property
    def noise(self) -> tuple[float, float, float, float]:
        """σ on (Γ, Γ̇, θ, θ̇), in the order of the state."""
        return (self.noise_line_angle, self.noise_line_angle_rate, self.noise_pitch,
                self.noise_pitch_rate)

    def model(self, publish_rate_hz: float) -> SensorModel:
        """The sensors of these parameters at ``publish_rate_hz`` (Hz)."""
        return SensorModel(self.noise, self.seed, round(self.latency_s * publish_rate_hz))


class SensorModel:
    """What the state sensors read: the true state ``latency`` periods ago, plus noise.

    Each publish period :meth:`read` takes the true snapshot and returns the (Γ, Γ̇, θ, θ̇) and
    centre-of-mass altitude the sensors give now: the values of ``latency`` periods before (the
    first ones until then), Γ, Γ̇, θ, θ̇ with zero-mean Gaussian noise of σ ``noise`` (rad,
    rad/s), drawn in order from a generator seeded with ``seed``. The altitude is delayed only.
    """

    def __init__(self, noise: tuple[float, float, float, float], seed: int,
                 latency: int) -> None:
        self.noise = np.asarray(noise, dtype=float)
        self._rng = np.random.default_rng(seed)
        self._past: deque[tuple[tuple[float, ...], float]] = deque(maxlen=latency + 1)
        # Once: asked every publish period, and numpy's any() cost ~15 µs a call.
        self.active = bool(np.any(self.noise > 0)) or latency != 0
        """Whether the sensors differ from the truth at all."""

    def read(self, snap: FlightSnapshot) -> tuple[tuple[float, ...], float]:
        """((Γ, Γ̇, θ, θ̇), altitude) as read now."""
        self._past.append((tuple(snap.state), snap.altitude))
        state, altitude = self._past[0]
        noisy = np.asarray(state) + self._rng.standard_normal(4) * self.noise
        return tuple(float(v) for v in noisy), altitude
