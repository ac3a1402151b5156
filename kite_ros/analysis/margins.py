"""Gain and phase margins of the linear laws (``pid``, ``lqr``) from the model's linearisation.

- The loop is broken at the plant input (δ command), r fixed, with the law as it runs: discrete
  at its control period, the plant (kite and δ servo) discretised with a zero-order hold.
- ``lqr``: L(z) = K (zI − A_d)⁻¹ B_d (its own design model, the integral of the Q error
  included); ``pid``: L(z) = l cos Γ/(∂Q/∂δ) · (K_p + K_i T/(z − 1)) · P_Γ(z).
- :func:`loop_margins`: classical gain margins in dB, phase margins in degrees, ``inf`` where
  the loop never crosses; :func:`disk_margin`: python-control's balanced disk margin
  (``control.disk_margins``, skew 0), the gain (dB) and phase (deg) variations the loop
  tolerates together, at every frequency at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import control
import numpy as np

from kite_ros.control.law import ActuatorLimits
from kite_ros.control.lqr import LqrWeights, design_gain
from kite_ros.control.pid import _MIN_SENSITIVITY, PidGains, sensitivities
from kite_ros.control.schedule import linear_model, trim
from kite_ros.model import KiteParams, useful_equilibrium

__all__ = ["disk_margin", "loop_margins", "lqr_loop", "margin_grid", "pid_loop"]

_FREQUENCIES = 40_000
_LQR_WEIGHTS = LqrWeights()  # the laws' defaults, as they fly
_PID_GAINS = PidGains()


def loop_margins(loop: control.StateSpace | control.TransferFunction,
                 ) -> tuple[float, float, float]:
    """(gain margin dB, phase margin deg, stability margin min|1 + L|) of the SISO loop ``loop``.

    The smallest over all crossings of L's response at 40 000 log-spaced frequencies (10⁻⁴
    rad/s to Nyquist for a discrete loop, to 10³ rad/s for a continuous one), each crossing
    interpolated linearly: the kite's pendulum mode is so lightly damped (about 0.005 1/s at
    0.2 rad/s) that python-control's own grid misplaces the crossings next to it. The phase
    margin is the distance of L's phase from −180° where |L| = 1; a gain margin below 0 dB is
    the gain reduction the loop tolerates.
    """
    system = control.ss(loop)
    top = math.pi / float(system.dt) if system.dt else 1.0e3
    h = _response(system, np.logspace(-4.0, math.log10(top), _FREQUENCIES))
    gains, margins_deg = [], []
    for i in np.flatnonzero(np.diff(np.sign(h.imag)) != 0):  # phase crossings of ±180°
        s_ = h[i].imag / (h[i].imag - h[i + 1].imag)
        crossing = h[i] + s_ * (h[i + 1] - h[i])
        if crossing.real < 0:
            gains.append(-20.0 * math.log10(abs(crossing.real)))
    if abs(h[-1].imag) < 1e-9 * abs(h[-1]) and h[-1].real < 0:  # exactly at Nyquist
        gains.append(-20.0 * math.log10(abs(h[-1].real)))
    size = np.abs(h) - 1.0
    for i in np.flatnonzero(np.diff(np.sign(size)) != 0):  # gain crossings
        s_ = size[i] / (size[i] - size[i + 1])
        crossing = h[i] + s_ * (h[i + 1] - h[i])
        margins_deg.append(180.0 - abs(math.degrees(np.angle(crossing))))
    gm = min(gains, key=abs) if gains else math.inf
    pm = min(margins_deg) if margins_deg else math.inf
    return gm, pm, float(np.min(np.abs(1.0 + h)))


def disk_margin(loop: control.StateSpace | control.TransferFunction,
                ) -> tuple[float, float, float]:
    """(disk margin α, disk gain margin dB, disk phase margin deg) of the SISO ``loop``.

    ``control.disk_margins``' result with skew 0 on 4 000 log-spaced frequencies from 10⁻⁴ rad/s to
    Nyquist (10³ rad/s for a continuous loop). α = 1/‖(S − T)/2‖∞; it bounds the classical
    margins from below: a loop with disk margins of 6 dB and 45° has classical ones at least
    as large.
    """
    system = control.ss(loop)
    top = math.pi / float(system.dt) if system.dt else 1.0e3
    omega = np.logspace(-4.0, math.log10(top) - 1e-9, 4000)
    # control.disk_margins' SISO computation, skew 0, on one batched frequency response of
    # S − I/2 (it solves (zI − A) x = B frequency by frequency: 4 000 solves a loop).
    one = control.ss([], [], [], np.eye(1))
    alpha = 1.0 / np.abs(_response(control.ss(one.feedback(system) - 0.5 * one), omega))
    with np.errstate(divide="ignore", invalid="ignore"):
        gamma_min = (1.0 - 0.5 * alpha) / (1.0 + 0.5 * alpha)  # the disk's real-axis ends
        gamma_max = (1.0 + 0.5 * alpha) / (1.0 - 0.5 * alpha)
        gain = 20.0 * np.log10(np.minimum(1.0 / gamma_min, gamma_max))
        cosine = (1.0 + gamma_min * gamma_max) / (gamma_min + gamma_max)
        phase = np.where(np.abs(cosine) >= 1.0, math.inf, np.rad2deg(np.arccos(cosine)))
    gain = np.where(np.isnan(gain), math.inf, gain)
    phase = np.where(np.isinf(gamma_max), 90.0, phase)
    return float(np.min(alpha)), float(np.min(gain)), float(np.min(phase))


def _response(system: control.StateSpace, omega: np.ndarray) -> np.ndarray:
    """The SISO ``system``'s frequency response at ``omega`` (rad/s), in one batched solve.

    C (zI − A)⁻¹ B + D with z = e^{jωT} for a discrete system of period T, jω otherwise.
    """
    dt = float(system.dt) if system.dt else 0.0
    point = np.exp(1j * omega * dt) if dt else 1j * omega
    a, b, c, d = (np.asarray(m, dtype=float) for m in (system.A, system.B, system.C, system.D))
    shifted = point[:, None, None] * np.eye(a.shape[0]) - a
    response = (c @ np.linalg.solve(shifted, np.broadcast_to(b, (omega.size, *b.shape))))
    return response[:, 0, 0] + d[0, 0]


def lqr_loop(params: KiteParams, setpoint: float, wind: float, limits: ActuatorLimits,
             period: float, near: tuple[float, float] | None = None,
             weights: LqrWeights = _LQR_WEIGHTS) -> control.StateSpace:
    """The ``lqr`` law's loop transfer at the δ input at ``wind`` (m/s), r fixed."""
    point = trim(params, setpoint, wind, limits, near=near)
    a, b = linear_model(params, point, limits)
    plant = control.c2d(control.ss(a, b, np.eye(a.shape[0]), 0.0), period, method="zoh")
    gain = design_gain(params, point, limits, period, weights)
    return control.ss(plant.A, plant.B, gain, 0.0, period)


def pid_loop(params: KiteParams, setpoint: float, wind: float, limits: ActuatorLimits,
             period: float, near: tuple[float, float] | None = None,
             gains: PidGains = _PID_GAINS) -> control.StateSpace:
    """The ``pid`` law's loop transfer at the δ input at ``wind`` (m/s), r fixed."""
    point = trim(params, setpoint, wind, limits, near=near)
    a, b = linear_model(params, point, limits)
    n = a.shape[0] - 1  # the law's own integral replaces the model's ∫e state
    output = np.zeros((1, n))
    output[0, 0] = params.l * math.cos(point.gamma)  # ΔQ = l cos Γ ΔΓ
    plant = control.c2d(control.ss(a[:n, :n], b[:n], output, 0.0), period, method="zoh")
    g_delta = sensitivities(params, point)[0]
    g_delta = math.copysign(max(abs(g_delta), _MIN_SENSITIVITY), g_delta)
    law = control.tf([gains.proportional, gains.integral * period - gains.proportional],
                     [1.0, -1.0], period) * (1.0 / g_delta)
    return control.series(plant, control.ss(law))


def margin_grid(params: KiteParams, deltas: Sequence[float], winds: Sequence[float],
                period: float = 0.05, delta_range: tuple[float, float] = (
                    math.radians(20.0), math.radians(80.0))) -> list[dict[str, Any]]:
    """Margins of ``pid`` and ``lqr`` at each (δ, W0): the setpoint is that point's Q.

    Rows: law, delta_deg, wind_m_s, gain_margin_db, phase_margin_deg, stability_margin
    (min |1 + L|), disk_margin, disk_gain_margin_db, disk_phase_margin_deg
    (:func:`disk_margin`) and ``stable`` (the
    closed loop's poles inside the unit circle); no row where the point has no equilibrium.
    """
    limits = ActuatorLimits(delta_range)
    rows: list[dict[str, Any]] = []
    for delta in deltas:
        for wind in winds:
            try:
                eq = useful_equilibrium(params, delta, wind)
            except ValueError:
                continue
            setpoint = params.l * math.sin(eq.gamma)
            for name, build in (("pid", pid_loop), ("lqr", lqr_loop)):
                try:
                    loop = build(params, setpoint, wind, limits, period,
                                 near=(eq.theta, delta))
                except ValueError:
                    continue
                gm, pm, sm = loop_margins(loop)
                alpha, dgm, dpm = disk_margin(loop)
                closed = control.feedback(loop, 1.0)
                stable = bool(np.all(np.abs(closed.poles()) < 1.0))
                rows.append({"law": name, "delta_deg": math.degrees(delta), "wind_m_s": wind,
                             "gain_margin_db": gm, "phase_margin_deg": pm,
                             "stability_margin": sm, "disk_margin": alpha,
                             "disk_gain_margin_db": dgm, "disk_phase_margin_deg": dpm,
                             "stable": int(stable)})
    return rows
