"""The model's scalar kernels (``kite_ros.model.scalar_math.scalar_kernel``) against the model.

A model function called with ``xp=SCALAR`` runs as straight-line code traced from itself; the
same function on a namespace of the same math functions that is not SCALAR runs its own body.
Both must give the same floats, bit for bit, over random states, bridles, lines and winds,
attached and stalled, for each kind of aerodynamics the kernels trace; the others (tabulated)
keep the generic path.
"""

from __future__ import annotations

import math
import random
from types import SimpleNamespace

import numpy as np
import pytest

from kite_ros.aero import LinearAero, TabulatedAero
from kite_ros.model import (
    Bridle,
    KiteParams,
    flight_events,
    line_tension,
    rk4_step,
    scalar_math,
    simulate,
    state_derivative,
)
from kite_ros.model.equilibrium import line_angle, pitch_balance
from kite_ros.model.scalar_math import SCALAR, scalar_kernel

#: The same functions as SCALAR, but not SCALAR: the model functions run their own bodies.
GENERIC = SimpleNamespace(**vars(SCALAR))

KITES = {
    "table1": KiteParams(),
    "linear": KiteParams(aero=LinearAero()),
    "heavier_shorter": KiteParams(m=0.45, l=60.0, r=0.8, r_g=0.22, x_com=0.35),
}


def _case(rng: random.Random, moving_line: bool) -> tuple[tuple[float, ...], Bridle, float]:
    x = (rng.uniform(0.05, 1.5), rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8),
         rng.uniform(-6.0, 6.0))
    line = ((rng.uniform(40.0, 150.0), rng.uniform(-3.0, 3.0), rng.uniform(-5.0, 5.0))
            if moving_line else (None, 0.0, 0.0))
    bridle = Bridle(rng.uniform(0.3, 1.4), rng.uniform(0.6, 1.4), rng.uniform(-1.0, 1.0),
                    rng.uniform(-20.0, 20.0), rng.uniform(-0.5, 0.5), rng.uniform(-5.0, 5.0),
                    *line)
    return x, bridle, rng.uniform(0.0, 20.0)


@pytest.mark.parametrize("moving_line", [False, True], ids=["fixed_line", "winch"])
@pytest.mark.parametrize("name", sorted(KITES))
def test_kernels_equal_the_model_bit_for_bit(name: str, moving_line: bool) -> None:
    params = KITES[name]
    rng = random.Random(f"{name}-{moving_line}")
    stalled = 0
    for _ in range(300):
        x, bridle, wind = _case(rng, moving_line)
        mid, end = (_case(rng, moving_line)[1:] for _ in range(2))
        bridles, winds = (bridle, mid[0], end[0]), (wind, mid[1], end[1])
        assert (state_derivative(params, x, bridle, wind, SCALAR)
                == state_derivative(params, x, bridle, wind, GENERIC))
        assert (line_tension(params, x, bridle, wind, SCALAR)
                == line_tension(params, x, bridle, wind, GENERIC))
        events = flight_events(params, x, bridle, wind, SCALAR)
        assert events == flight_events(params, x, bridle, wind, GENERIC)
        assert (rk4_step(params, x, 0.01, bridles, winds, SCALAR)
                == rk4_step(params, x, 0.01, bridles, winds, GENERIC))
        stalled += events["stall"] < 0
    # Both branches of the flat plate's stall law are exercised; the linear law never stalls.
    assert 30 < stalled < 270 if math.isfinite(params.alpha_stall) else stalled == 0
    layout = ("state", "bridle", "float")
    assert scalar_kernel(state_derivative, params, layout, not moving_line) is not None


def test_a_flight_is_the_same_flight_bit_for_bit() -> None:
    params = KITES["table1"]

    def fly(xp: SimpleNamespace) -> list[tuple[float, ...]]:
        # simulate's fixed-step loop, as it calls rk4_step, with ``xp`` for SCALAR.
        x = (0.9, 0.0, 0.1, 0.0)
        out = [x]
        for i in range(2000):
            t = i * 0.01
            bridles = tuple(Bridle(0.7 + 0.1 * math.sin(s), 1.0, 0.1 * math.cos(s),
                                   -0.1 * math.sin(s)) for s in (t, t + 0.005, t + 0.01))
            x = rk4_step(params, x, 0.01, bridles, (6.0 + math.sin(t), 6.0, 6.0), xp)
            out.append(x)
        return out

    assert fly(SCALAR) == fly(GENERIC)


def test_tabulated_aerodynamics_keep_the_generic_path() -> None:
    alpha = np.radians([-90.0, 0.0, 90.0])
    params = KiteParams(aero=TabulatedAero(alpha, [-1.2, 0.0, 1.2], [0.5, 0.2, 0.5]))
    assert scalar_kernel(state_derivative, params, ("state", "bridle", "float"), True) is None
    x, bridle = (0.9, 0.1, 0.1, -0.2), Bridle(0.8, 1.0)
    assert (state_derivative(params, x, bridle, 6.0, SCALAR)
            == state_derivative(params, x, bridle, 6.0, GENERIC))
    assert simulate(params, 1.0, 0.8, 6.0, x, dt=0.01).x.shape == (101, 4)


def test_clear_kernels_traces_the_model_again() -> None:
    params = KITES["table1"]
    layout = ("state", "bridle", "float")
    first = scalar_kernel(state_derivative, params, layout, True)
    assert scalar_kernel(state_derivative, params, layout, True) is first
    scalar_math.clear_kernels()
    again = scalar_kernel(state_derivative, params, layout, True)
    assert again is not None and again is not first


@pytest.mark.parametrize("name", sorted(KITES))
def test_equilibrium_residuals_equal_the_model_bit_for_bit(name: str) -> None:
    """eq. 23's residual and eq. 24's line angle, traced: the root finders' scalar refinement."""
    params = KITES[name]
    rng = random.Random(f"equilibrium-{name}")
    for _ in range(2000):
        theta, delta = rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 1.5)
        wind, r = rng.uniform(0.0, 20.0), rng.uniform(0.5, 1.5)
        assert (pitch_balance(params, theta, delta, wind, r, SCALAR)
                == pitch_balance(params, theta, delta, wind, r, GENERIC))
        assert (pitch_balance(params, theta, delta, wind, xp=SCALAR)
                == pitch_balance(params, theta, delta, wind, xp=GENERIC))
        assert line_angle(params, theta, wind, SCALAR) == line_angle(params, theta, wind, GENERIC)
    assert scalar_kernel(pitch_balance, params, ("float",) * 4, True, lambda v: (v,)) is not None


def test_a_kernel_takes_min_and_max_as_the_builtins_and_skips_only_values_that_cannot_raise():
    """``_run``'s trimming: the builtins' answers on NaN and signed zeros, the same exceptions."""
    source = "\n".join([
        "def kernel(a, b, c):",
        "    t0 = np.maximum(a, b)",
        "    t1 = np.minimum(a, (-0.0))",
        "    t2 = a * c",  # read by no output, cannot raise: dropped
        "    t3 = b / c",  # read by no output, can raise: kept
        "    t4 = np.sqrt(c)",  # the same
        "    return (t0, t1,)", ""])
    kernel = scalar_math._run(source, "lean")
    names = set(kernel.__code__.co_varnames)
    assert {"t3", "t4"} <= names and "t2" not in names
    assert "max" not in kernel.__code__.co_names and "min" not in kernel.__code__.co_names
    values = (0.0, -0.0, 1.5, -2.0, math.inf, -math.inf, math.nan)
    for a in values:
        for b in values:
            got = kernel(a, b, 4.0)
            for value, want in zip(got, (max(a, b), min(a, -0.0)), strict=True):
                assert repr(value) == repr(want), (a, b)  # NaN, -0.0 and 0.0 told apart
    with pytest.raises(ZeroDivisionError):
        kernel(1.0, 2.0, 0.0)
    with pytest.raises(ValueError, match="math domain"):
        kernel(1.0, 2.0, -1.0)


def _wind_then_state(params, wind, state, xp):
    """A model function of a float, then a state: a layout none of the library's has."""
    gamma, gamma_rate, theta, theta_rate = state
    return (wind * xp.cos(gamma) + params.m * theta_rate, xp.sin(theta) - gamma_rate * wind)


def test_a_kernel_takes_a_state_after_a_float_in_the_layouts_order():
    # The kernel's arguments are the layout's, flattened in order: the float, then the
    # state's four, each named once.
    params = KiteParams()
    kernel = scalar_kernel(_wind_then_state, params, ("float", "state"), True)
    assert kernel is not None
    wind, state = 6.5, (0.7, -0.2, 0.3, 0.05)
    assert kernel(wind, *state) == (wind * math.cos(0.7) + params.m * 0.05,
                                    math.sin(0.3) - (-0.2) * wind)


def test_a_kite_of_a_subclass_of_kite_params_has_no_kernel():
    # Only KiteParams itself is traced: a subclass may compute what the tracer cannot see.
    class Heavier(KiteParams):
        pass

    kite = Heavier()
    assert scalar_kernel(pitch_balance, kite, ("float",) * 4, True) is None
    assert scalar_kernel(line_angle, kite, ("float", "float"), True) is None
    # and its model functions keep the generic path, with the same numbers
    assert pitch_balance(kite, 0.3, 0.9, 7.0, 1.0, SCALAR) == pitch_balance(
        kite, 0.3, 0.9, 7.0, 1.0, GENERIC)


def test_a_kernels_code_names_the_model_function_it_was_traced_from(monkeypatch):
    # A traceback through a Python kernel shows "<rk4_step traced>", not "<None traced>".
    monkeypatch.setenv("KITE_ROS_SCALAR", "python")
    scalar_math.clear_kernels()
    try:
        kernel = scalar_kernel(rk4_step, KiteParams(), ("state", "float", "bridles", "floats"),
                               True)
        assert kernel is not None
        assert kernel.__code__.co_filename == "<rk4_step traced>"
    finally:
        scalar_math.clear_kernels()
