"""Linearisation of many equilibria at once: stacked Jacobians and their spectra.

:func:`kite_ros.model.jacobian` differentiates :func:`~kite_ros.model.state_derivative` at one
state. The stability map needs it at tens of thousands of states, so :func:`jacobians` takes the
same central differences (same step rule) for a stack of states in one call of the model's
vectorised right-hand side, and :func:`spectra` hands the stack to ``np.linalg.eigvals``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kite_ros.model import Bridle, KiteParams, state_derivative

__all__ = ["Spectrum", "jacobians", "spectra"]


def jacobians(
    params: KiteParams,
    states: Any,
    delta: Any,
    wind: Any,
    r: Any = None,
    step: float = 1e-6,
) -> np.ndarray:
    """∂ẋ/∂x at N states with a fixed bridle, as a stack of 4×4 matrices.

    Parameters
    ----------
    params
        Kite parameters.
    states
        States (Γ, Γ̇, θ, θ̇) in rad and rad/s, shape (4, N) or (4,).
    delta
        Bridle angle δ (rad), a number or shape (N,).
    wind
        Wind speed W0 (m/s), a number or shape (N,).
    r
        Bridle length (m); ``params.r`` by default.
    step
        Relative finite-difference step, as in :func:`kite_ros.model.jacobian`.

    Returns
    -------
    numpy.ndarray
        Shape (N, 4, 4) (or (4, 4) for a single state): row i, column j is ∂ẋ_i/∂x_j (1/s for the
        rate rows' angle columns, etc., in the units of the state).

    """
    states = np.asarray(states, dtype=float)
    single = states.ndim == 1
    states = states.reshape(4, -1)
    n = states.shape[1]
    delta = np.broadcast_to(np.asarray(delta, dtype=float), (n,))
    wind = np.broadcast_to(np.asarray(wind, dtype=float), (n,))
    r = params.r if r is None else np.broadcast_to(np.asarray(r, dtype=float), (n,))
    h = step * np.maximum(1.0, np.abs(states))  # (4, N)
    # Columns 0..3 push state j up by h_j, columns 4..7 push it down: shape (4, 8, N).
    offsets = np.zeros((4, 8, n))
    for j in range(4):
        offsets[j, j] = h[j]
        offsets[j, 4 + j] = -h[j]
    perturbed = states[:, None, :] + offsets
    bridle = Bridle(delta[None, :], r if np.ndim(r) == 0 else r[None, :])
    derivative = np.array(state_derivative(params, perturbed, bridle, wind[None, :]))  # (4, 8, N)
    matrices = (derivative[:, :4, :] - derivative[:, 4:, :]) / (2.0 * h[None, :, :])
    matrices = np.moveaxis(matrices, 2, 0)  # (N, 4, 4)
    return matrices[0] if single else matrices


class Spectrum:
    """Eigenvalues of a stack of Jacobians and the one that decides stability.

    Attributes
    ----------
    eigenvalues
        Shape (N, 4), complex (1/s), sorted by decreasing real part.
    abscissa
        Largest real part (1/s), shape (N,): negative for an asymptotically stable fixed point.
    frequency
        |Im| of that eigenvalue (rad/s): nonzero when stability is lost to an oscillation (Hopf).

    """

    def __init__(self, matrices: np.ndarray) -> None:
        values = np.linalg.eigvals(np.asarray(matrices, dtype=float))
        order = np.argsort(-values.real, axis=-1, kind="stable")
        self.eigenvalues = np.take_along_axis(values, order, axis=-1)
        self.abscissa = self.eigenvalues[..., 0].real
        self.frequency = np.abs(self.eigenvalues[..., 0].imag)

    @property
    def stable(self) -> np.ndarray:
        """Whether every eigenvalue has a negative real part."""
        return self.abscissa < 0


def spectra(matrices: np.ndarray) -> Spectrum:
    """The :class:`Spectrum` of a stack of 4×4 Jacobians (shape (..., 4, 4))."""
    return Spectrum(matrices)
