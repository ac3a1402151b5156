"""kite_ros.model.dynamics: energy and kinematics, fast enough for a mutation run.

test_dynamics_derivation's energy balances fly 100 s (100 000 fixed steps among them), which
mutmut's trampolines make too slow to run per mutant, so the mutation run leaves them out. These
are their short versions (5-10 s of the same free double pendulum and reeled line, the same
tolerances), plus the kinematics of eqs. 1-2 against finite differences, and so keep energy()
and the conservative terms of state_derivative under test in the mutation run as well.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_dynamics_derivation import free_pendulum, reeled_line_energy

from kite_ros.model import KiteParams, simulate
from kite_ros.model.dynamics import Bridle, com_position, com_velocity, energy
from kite_ros.model.scalar_math import SCALAR


def test_the_centre_of_mass_moves_as_its_position_differentiates():
    params = KiteParams()
    x = np.array([0.9, 0.03, 0.35, -0.4])
    bridle = Bridle(0.95, 1.05, delta_rate=0.2, r_rate=-0.1, l=98.0, l_rate=0.7)

    def position(t):
        moved = x + t * np.array([x[1], 0.0, x[3], 0.0])
        return np.array(com_position(params, moved, Bridle(
            bridle.delta + t * bridle.delta_rate, bridle.r + t * bridle.r_rate,
            l=bridle.l + t * bridle.l_rate)))

    h = 1e-5
    expected = (position(h) - position(-h)) / (2 * h)
    got = np.array(com_velocity(params, x, bridle))
    np.testing.assert_allclose(got, expected, rtol=1e-8)
    assert np.array(com_velocity(params, x, bridle, SCALAR)) == pytest.approx(got, rel=1e-14)
    # Eq. 1 itself: Q at l along the line, G at r along φ = δ − θ.
    xg, zg = com_position(params, x, bridle)
    phi = bridle.delta - x[2]
    assert (xg, zg) == pytest.approx((98.0 * math.cos(0.9) + 1.05 * math.cos(phi),
                                      98.0 * math.sin(0.9) + 1.05 * math.sin(phi)), rel=1e-15)
    # A fixed line is params.l long.
    fixed = com_position(params, x, Bridle(0.95, 1.05))
    assert fixed[1] == pytest.approx(params.l * math.sin(0.9) + 1.05 * math.sin(phi), rel=1e-15)


def test_energy_is_kinetic_plus_potential_of_the_centre_of_mass():
    params = KiteParams()
    x = np.array([0.9, 0.03, 0.35, -0.4])
    bridle = Bridle(0.95, 1.05, delta_rate=0.2, r_rate=-0.1)
    vx, vz = com_velocity(params, x, bridle)
    _, zg = com_position(params, x, bridle)
    expected = (0.5 * params.m * (vx**2 + vz**2) + 0.5 * params.inertia * 0.4**2
                + params.m * params.g * zg)
    assert energy(params, x, bridle) == pytest.approx(expected, rel=1e-15)


def test_a_free_double_pendulum_keeps_its_energy_for_five_seconds():
    """The first 5 s of test_energy_conserved_without_aerodynamics, with its tolerance."""
    params, delta, x0 = free_pendulum()
    traj = simulate(params, 5.0, delta, 0.0, x0=x0, rtol=1e-11, atol=1e-12)
    assert traj.t[-1] == pytest.approx(5.0)
    e = energy(params, traj.x.T, Bridle(delta, params.r))
    assert np.ptp(e) / abs(e[0]) < 1e-8
    assert np.ptp(traj.x[:, 0]) > math.radians(30)  # it swings
    assert np.ptp(traj.x[:, 2]) > math.radians(30)  # and so does the bridle


def test_the_reeled_line_work_balances_the_energy_for_ten_seconds():
    """test_energy_balance_with_the_winch_reeling on a faster line: ±5 m every 10 s, for 10 s."""
    run, kite_energy, winch_work = reeled_line_energy(5.0, 10.0, 10.0)
    assert run.t[-1] == pytest.approx(10.0)
    exchanged = np.ptp(winch_work)
    assert exchanged > 5.0
    balance = kite_energy - kite_energy[0] + winch_work
    assert np.max(np.abs(balance)) < 1e-8 * exchanged
    assert np.ptp(kite_energy) > 0.3 * exchanged
