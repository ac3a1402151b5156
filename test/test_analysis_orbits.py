"""Periodic orbits: they close, their multipliers are right, and the branches look like Fig. 9."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kite_ros.analysis.bifurcation import continuous_params, criticality
from kite_ros.analysis.orbits import (
    OrbitBranch,
    PeriodicOrbit,
    Shooting,
    _mark,
    continue_from_hopf,
    orbit_at,
)
from kite_ros.analysis.stability_map import hopf_points
from kite_ros.model import KiteParams, simulate

PARAMS = KiteParams()
SMOOTH = continuous_params(PARAMS)


@pytest.fixture(scope="module")
def branch_65():
    found, _ = hopf_points(SMOOTH, 6.5, np.radians(np.arange(55.0, 80.0, 0.25)))
    assert len(found) == 2
    return found, continue_from_hopf(SMOOTH, found[0], stall_angle=PARAMS.alpha_stall)


def test_batched_flow_equals_the_scalar_loop():
    nodes = np.array([[1.2, 0.0, 0.2, 0.0], [1.1, 0.01, 0.25, -0.05], [1.25, -0.02, 0.18, 0.1]])
    fast = Shooting(SMOOTH, 6.5, segments=3, steps_per_segment=10)
    slow = Shooting(SMOOTH, 6.5, segments=3, steps_per_segment=10, batch=False)
    for a, b in zip(fast.flow(nodes, 18.0, 1.17), slow.flow(nodes, 18.0, 1.17)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_orbit_returns_to_its_start_after_its_period(branch_65):
    _, branch = branch_65
    orbit = orbit_at(SMOOTH, branch, math.radians(67.0))
    assert orbit.delta == pytest.approx(math.radians(67.0))
    # An independent integrator (adaptive DOP853) closes the orbit after one period...
    run = simulate(SMOOTH, orbit.period, orbit.delta, 6.5, x0=orbit.nodes[0], rtol=1e-11,
                   atol=1e-12)
    np.testing.assert_allclose(run.x[-1], orbit.nodes[0], atol=1e-7)
    # ...and not before: the orbit is not a fixed point, and T is its least period.
    half = simulate(SMOOTH, orbit.period / 2, orbit.delta, 6.5, x0=orbit.nodes[0])
    assert abs(half.x[-1, 0] - orbit.nodes[0, 0]) > math.radians(3.0)
    assert 15.0 < orbit.period < 22.0 and orbit.alpha_max < PARAMS.alpha_stall


def test_floquet_multipliers(branch_65):
    _, branch = branch_65
    for orbit in branch.orbits:
        assert abs(orbit.trivial_multiplier - 1.0) < 1e-6
    orbit = orbit_at(SMOOTH, branch, math.radians(67.0))
    # The monodromy matrix by central differences of the model's fixed-step simulator flow,
    # with steps that divide the period exactly.
    h = 1e-6
    dt = orbit.period / 4000
    columns = []
    for j in range(4):
        ends = []
        for sign in (1.0, -1.0):
            x0 = orbit.nodes[0].copy()
            x0[j] += sign * h
            ends.append(simulate(SMOOTH, orbit.period, orbit.delta, 6.5, x0=x0, dt=dt).x[-1])
        columns.append((ends[0] - ends[1]) / (2 * h))
    reference = np.sort(np.abs(np.linalg.eigvals(np.array(columns).T)))[::-1]
    np.testing.assert_allclose(np.abs(orbit.multipliers[:2]), reference[:2], atol=1e-5)
    assert orbit.stable and 0.5 < abs(orbit.nontrivial_multipliers[0]) < 0.9


def test_branch_at_6_5_joins_two_supercritical_hopf_points(branch_65):
    found, branch = branch_65
    assert branch.ended_by == "hopf"
    assert branch.events[-1].delta == pytest.approx(found[1].delta, abs=math.radians(0.1))
    assert branch.criticality == "supercritical"
    assert all(o.stable for o in branch.orbits)
    assert np.all(branch.valid)  # never stalls at 6.5 m/s
    assert not [e for e in branch.events if e.kind == "fold"]


def test_lower_branch_at_7_5_subcritical_then_cyclic_fold_then_stall():
    found, _ = hopf_points(SMOOTH, 7.5, np.radians(np.arange(55.0, 70.0, 0.25)))
    hopf = found[0]
    branch = continue_from_hopf(SMOOTH, hopf, stall_angle=PARAMS.alpha_stall)
    assert criticality(hopf, branch) == "subcritical"
    kinds = [e.kind for e in branch.events]
    assert kinds.count("fold") == 1 and branch.ended_by == "stall"
    fold = next(e for e in branch.events if e.kind == "fold")
    # Unstable orbits born at the Hopf point (on its stable side) turn at the fold in δ and
    # come back stable: the multiplier that passes +1 there is the fold's.
    assert not branch.orbits[0].stable and branch.orbits[fold.index].stable
    assert all(not o.stable for o in branch.orbits[: fold.index - 1])
    assert fold.delta < hopf.delta
    stall = next(e for e in branch.events if e.kind == "stall")
    assert stall.delta > fold.delta
    assert branch.orbits[-1].alpha_max >= PARAMS.alpha_stall > branch.orbits[-2].alpha_max


def synthetic_orbit(delta: float, multipliers, alpha_max: float = 0.1,
                    gamma_max: float = 1.2) -> PeriodicOrbit:
    """An orbit with given nontrivial multipliers (the trivial one is 1), for the classifier."""
    x = np.zeros((2, 4))
    x[:, 0] = (0.9, gamma_max)
    return PeriodicOrbit(delta=delta, wind=7.0, period=10.0, nodes=np.zeros((1, 4)),
                         t=np.array([0.0, 10.0]), x=x,
                         multipliers=np.array([1.0, *multipliers], complex),
                         alpha=np.array([0.0, alpha_max]))


# No Table 1 branch has a period doubling or a torus bifurcation, so the classification of a
# crossing of the unit circle is checked on synthetic pairs of orbits, δ = 1.0 then 1.1 rad.
@pytest.mark.parametrize(("before", "after", "turns", "kinds", "at"), [
    ((0.9, 0.5, 0.1), (1.1, 0.5, 0.1), False, ["stability"], 0.5),
    ((0.9, 0.5, 0.1), (1.1, 0.5, 0.1), True, ["fold", "stability"], 0.5),
    ((-0.9, 0.5, 0.1), (-1.1, 0.5, 0.1), False, ["stability", "period-doubling"], 0.5),
    ((0.6 + 0.6j, 0.6 - 0.6j, 0.1), (0.8 + 0.8j, 0.8 - 0.8j, 0.1), False,
     ["stability", "torus"], (0.6 * 2**0.5 - 1) / (0.6 * 2**0.5 - 0.8 * 2**0.5)),
    ((0.5, 0.4, 0.1), (0.6, 0.4, 0.1), False, [], None),
], ids=["+1", "fold", "-1", "complex pair", "inside"])
def test_a_multiplier_leaving_the_unit_circle_is_classified_and_located(before, after, turns,
                                                                         kinds, at):
    branch = OrbitBranch(hopf=None, stall_angle=math.radians(30.0))
    branch.orbits.append(synthetic_orbit(1.0, before))
    old_tangent = np.array([0.0, 0.0, 1.0])
    _mark(branch, synthetic_orbit(1.1, after), -old_tangent if turns else old_tangent,
          old_tangent)
    assert [e.kind for e in branch.events] == kinds
    for event in branch.events:
        assert event.index == 1
        if event.kind != "fold":
            assert event.delta == pytest.approx(1.0 + 0.1 * at, abs=1e-12)


def test_stall_and_zenith_are_marked_where_they_are_reached():
    branch = OrbitBranch(hopf=None, stall_angle=0.5)
    branch.orbits.append(synthetic_orbit(1.0, (0.5, 0.4, 0.1), alpha_max=0.4))
    tangent = np.array([0.0, 0.0, 1.0])
    _mark(branch, synthetic_orbit(1.1, (0.5, 0.4, 0.1), alpha_max=0.6, gamma_max=1.5),
          tangent, tangent)
    branch.orbits.append(synthetic_orbit(1.1, (0.5, 0.4, 0.1), alpha_max=0.6, gamma_max=1.5))
    _mark(branch, synthetic_orbit(1.2, (0.5, 0.4, 0.1), alpha_max=0.7, gamma_max=1.7),
          tangent, tangent)
    stall, zenith = branch.events
    assert stall.kind == "stall" and stall.index == 1 and stall.delta == pytest.approx(1.05)
    assert zenith.kind == "zenith" and zenith.index == 2
    assert zenith.delta == pytest.approx(1.1 + 0.1 * (math.pi / 2 - 1.5) / 0.2)
    assert zenith.gamma_max == pytest.approx(math.pi / 2)
