"""Linear stability of an equilibrium: Jacobian, eigenvalues and the kite's two modes (section 4).

The state x = (Γ, Γ̇, θ, θ̇) has four eigenvalues, ν = η ± iω for each oscillatory mode. The paper
names the two modes by their motion: the *pitch mode*, fast and heavily damped, in which the line
stays calm and the kite rotates about Q, and the *pendulum mode*, slow and lightly damped, in which
the line swings. Modes are told apart here by that same criterion, the share of Γ in the
eigenvector (scaled by the line and bridle lengths, so both are displacements in metres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kite_ros.model.dynamics import Bridle, state_derivative
from kite_ros.model.equilibrium import Equilibrium, useful_equilibrium
from kite_ros.model.params import KiteParams

__all__ = ["Mode", "eigenmodes", "jacobian", "modes"]


def jacobian(
    params: KiteParams, state: Any, bridle: Bridle, wind: float, step: float = 1e-6
) -> np.ndarray:
    """∂ẋ/∂x (4×4) at ``state`` by central differences, evaluated for four states at once."""
    state = np.asarray(state, dtype=float)
    h = step * np.maximum(1.0, np.abs(state))
    perturbed = np.concatenate([state[:, None] + np.diag(h), state[:, None] - np.diag(h)], axis=1)
    derivative = np.array(state_derivative(params, perturbed, bridle, wind))
    return (derivative[:, :4] - derivative[:, 4:]) / (2.0 * h)


@dataclass(frozen=True)
class Mode:
    """One eigenmode of the linearised kite.

    Attributes
    ----------
    name
        ``'pitch'`` or ``'pendulum'``.
    eigenvalue
        ν = η + iω (1/s), the one with ω ≥ 0 of a complex pair.
    vector
        Eigenvector over (Γ, Γ̇, θ, θ̇), normalised so the larger of the Γ, θ entries is 1.

    """

    name: str
    eigenvalue: complex
    vector: np.ndarray

    @property
    def eta(self) -> float:
        """Real part η (1/s): negative for a decaying mode."""
        return self.eigenvalue.real

    @property
    def omega(self) -> float:
        """Imaginary part ω (rad/s)."""
        return abs(self.eigenvalue.imag)

    @property
    def half_life(self) -> float:
        """Damping time T½ = −ln 2 / η (s); negative means the amplitude doubles in |T½|."""
        return -math.log(2.0) / self.eta if self.eta != 0 else math.inf

    @property
    def period(self) -> float:
        """Period 2π/ω (s); infinite for a real eigenvalue."""
        return 2.0 * math.pi / self.omega if self.omega > 0 else math.inf

    @property
    def stable(self) -> bool:
        """Whether the mode decays."""
        return self.eta < 0

    @property
    def theta_over_gamma(self) -> complex:
        """Mode shape: θ amplitude relative to Γ, as a complex number (ratio and phase)."""
        return complex(self.vector[2] / self.vector[0])


def eigenmodes(matrix: np.ndarray, l: float, r: float) -> list[Mode]:
    """Split the eigenvalues of a 4×4 kite Jacobian into a pitch and a pendulum mode.

    Complex pairs give one mode each; real eigenvalues are grouped in pairs by their eigenvector.
    The mode whose eigenvectors move the line most (|Γ|·l against |θ|·r) is the pendulum mode.
    """
    values, vectors = np.linalg.eig(matrix)
    keep = [i for i in range(4) if values[i].imag >= 0]
    reals = [i for i in keep if values[i].imag == 0]
    complexes = [i for i in keep if values[i].imag > 0]

    def line_share(i: int) -> float:
        v = vectors[:, i]
        return abs(v[0]) * l / (abs(v[0]) * l + abs(v[2]) * r)

    # Each complex pair is a mode; two real roots make one (overdamped) mode. The two real roots
    # that go together are those whose eigenvectors are most alike in line share.
    groups: list[list[int]] = [[i] for i in complexes]
    if reals:
        reals.sort(key=line_share)
        groups += [reals[k : k + 2] for k in range(0, len(reals), 2)]
    groups.sort(key=lambda g: np.mean([line_share(i) for i in g]))
    result = []
    for name, group in zip(("pitch", "pendulum"), groups, strict=False):
        # For an overdamped pair, report the slower root (it sets the decay).
        i = max(group, key=lambda j: values[j].real)
        v = vectors[:, i]
        v = v / (v[0] if abs(v[0]) * l >= abs(v[2]) * r else v[2])
        result.append(Mode(name, complex(values[i]), v))
    return result


def modes(
    params: KiteParams,
    delta: float,
    wind: float,
    equilibrium: Equilibrium | None = None,
) -> list[Mode]:
    """The modes of the useful equilibrium (point P) at bridle angle δ (rad) and wind W0 (m/s).

    Returns ``[pitch, pendulum]``; raises ``ValueError`` when there is no useful equilibrium.
    """
    eq = equilibrium or useful_equilibrium(params, delta, wind)
    a = jacobian(params, eq.state, Bridle(eq.delta, eq.r), eq.wind)
    return eigenmodes(a, params.l, eq.r)
