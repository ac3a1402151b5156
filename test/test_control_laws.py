"""The control laws (kite_ros.control): protocol, signs, saturation, anti-windup, gain tables.

Pure tests, no ROS. The laws are stepped on hand-made measurements, or flown with ``fly``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from kite_ros.control import (
    LAWS,
    ActuatorLimits,
    Command,
    ControlLaw,
    Measurement,
    WinchMode,
    fly,
    make_law,
    settings_from,
)
from kite_ros.control.lqr import Lqr, LqrWeights, design_gain
from kite_ros.control.pid import Pid, PidGains, sensitivities
from kite_ros.control.schedule import (
    ENVELOPE_MARGIN,
    WIND_GRID,
    WindTable,
    envelope_top,
    linear_model,
    reachable_setpoint,
    state_names,
    trim,
)
from kite_ros.model import (
    KiteParams,
    jacobian,
    line_angle,
    pitch_balance,
    rk4_step,
    useful_equilibrium,
)
from kite_ros.model.dynamics import Bridle

PARAMS = KiteParams()
PERIOD = 0.05
DELTA_55 = math.radians(55)
PAPER_RANGE = (math.radians(38.5), DELTA_55)
R_RANGE = (0.7, 1.3)
START = useful_equilibrium(PARAMS, DELTA_55, 7.0)
SETPOINT = PARAMS.l * math.sin(START.gamma)


class HoldLaw:
    """A user's own law: holds the bridle where it was when reset."""

    def __init__(self, params, limits, setpoint, period):
        self.setpoint = setpoint
        self.delta = math.nan

    def reset(self, measurement):
        self.delta = measurement.delta

    def update(self, measurement):
        return Command(self.delta, measurement.r)


class SetLaw(HoldLaw):
    """A user's law with settings of its own: it keeps what it was given."""

    def __init__(self, params, limits, setpoint, period, settings=None):
        super().__init__(params, limits, setpoint, period)
        self.settings = settings


class NotALaw:
    def __init__(self, params, limits, setpoint, period):
        pass


def measurement(wind=7.0, gamma=START.gamma, theta=START.theta, delta=DELTA_55, r=1.0):
    return Measurement(t=0.0, wind=wind, gamma=gamma, gamma_rate=0.0, theta=theta,
                       theta_rate=0.0, delta=delta, r=r,
                       altitude_q=PARAMS.l * math.sin(gamma))


def build(name, r_range=None, delta_range=PAPER_RANGE):
    return make_law(name, PARAMS, ActuatorLimits(delta_range, r_range), SETPOINT, PERIOD)


# --- the protocol -------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["open_loop", "pid", "lqr"])
def test_laws_are_built_by_name_and_implement_the_protocol(name):
    assert name in LAWS
    law = build(name)
    assert isinstance(law, ControlLaw)
    command = law.update(measurement())
    # At the trim it starts from, every law commands that trim.
    assert command.delta == pytest.approx(DELTA_55, abs=1e-6)
    assert command.r == 1.0 and not command.saturated


def test_a_user_law_is_loaded_by_its_import_path():
    law = make_law(f"{__name__}:HoldLaw", PARAMS, ActuatorLimits(PAPER_RANGE), SETPOINT, PERIOD)
    assert isinstance(law, HoldLaw)
    flight = fly(PARAMS, law, 7.5, 2.0)  # the same object flies
    assert np.all(flight.delta_command == DELTA_55)


@pytest.mark.parametrize(("spec", "match"), [
    ("no_such_law", "unknown control law 'no_such_law'.*lqr.*open_loop.*pid"),
    ("no_such_module:Law", "'no_such_module:Law': cannot import 'no_such_module'"),
    (f"{__name__}:Missing", f"'{__name__}:Missing': '{__name__}' has no 'Missing'"),
    (f"{__name__}:NotALaw", "does not implement the ControlLaw protocol"),
    (f"{__name__}:PARAMS", "is not a class or function"),
])
def test_a_bad_name_or_path_is_a_value_error_naming_it(spec, match):
    with pytest.raises(ValueError, match=match):
        make_law(spec, PARAMS, ActuatorLimits(PAPER_RANGE), SETPOINT, PERIOD)


def test_laws_take_their_own_settings_by_name():
    limits = ActuatorLimits(PAPER_RANGE, R_RANGE)
    pid = make_law("pid", PARAMS, limits, SETPOINT, PERIOD,
                   settings={"proportional": 0.5, "integral": 0})
    assert pid.gains == PidGains(proportional=0.5, integral=0.0)
    assert isinstance(pid.gains.integral, float)  # an integer is taken for a float
    lqr = make_law("lqr", PARAMS, limits, SETPOINT, PERIOD, settings={"altitude": 0.1})
    assert lqr.weights == LqrWeights(altitude=0.1)
    # The winch mode's bridle law gets them too.
    winch = make_law("pid", PARAMS, ActuatorLimits(PAPER_RANGE, R_RANGE, l_range=(60.0, 140.0)),
                     SETPOINT, PERIOD, settings={"tracking_time": 3.0})
    assert isinstance(winch, WinchMode) and winch.inner.gains == PidGains(tracking_time=3.0)
    # No settings (or empty ones): the defaults, and a user's law is called as before.
    assert make_law("pid", PARAMS, limits, SETPOINT, PERIOD, settings={}).gains == PidGains()
    assert make_law(f"{__name__}:HoldLaw", PARAMS, limits, SETPOINT, PERIOD, settings={})
    user = make_law(f"{__name__}:SetLaw", PARAMS, limits, SETPOINT, PERIOD,
                    settings={"anything": "as given"})
    assert user.settings == {"anything": "as given"}


def test_nmpc_takes_its_settings_by_name():
    from kite_ros.control.nmpc import NmpcParams

    # (compiled: a flag among them, and no compile for a law that does not solve here.)
    law = make_law("nmpc", PARAMS, ActuatorLimits(PAPER_RANGE, R_RANGE), SETPOINT, PERIOD,
                   settings={"sensor_lag": 0.2, "max_iterations": 2, "compiled": False})
    assert law.settings == NmpcParams(sensor_lag=0.2, max_iterations=2, compiled=False)
    assert law._in_flight.maxlen == 4  # 0.2 s of 50 ms periods


@pytest.mark.parametrize(("spec", "settings", "match"), [
    ("pid", {"proportionl": 1.0}, r"PidGains has no setting 'proportionl' \(did you mean "
                                  r"'proportional'\? it has proportional, integral, derivative"),
    ("lqr", {"altitude": "high"}, r"LqrWeights.altitude takes a number \(default 0.25\), got "
                                  r"'high'"),
    ("lqr", {"altitude": True}, "LqrWeights.altitude takes a number"),
    ("pid", {"integral": math.nan}, "PidGains.integral must be finite, got nan"),
    ("pid", {"integral": -math.inf}, "PidGains.integral must be finite"),
    ("open_loop", {"proportional": 1.0}, r"'open_loop' takes no settings \(given proportional"),
    (f"{__name__}:HoldLaw", {"x": 1}, "takes no settings"),
])
def test_a_bad_setting_is_a_value_error_naming_it(spec, settings, match):
    with pytest.raises(ValueError, match=match):
        make_law(spec, PARAMS, ActuatorLimits(PAPER_RANGE, R_RANGE), SETPOINT, PERIOD,
                 settings=settings)


def test_settings_from_takes_each_fields_own_type():
    from kite_ros.control.nmpc import NmpcParams

    settings = settings_from(NmpcParams, {"substeps": 2, "compiled": False, "qp_solver": "qrqp",
                                          "horizon": 2})
    assert settings == NmpcParams(substeps=2, compiled=False, qp_solver="qrqp", horizon=2.0)
    for name, value, match in (("substeps", 1.5, "takes an integer \\(default 1\\), got 1.5"),
                               ("substeps", True, "takes an integer"),
                               ("compiled", 1, "takes true or false"),
                               ("qp_solver", 3, "takes a string")):
        with pytest.raises(ValueError, match=f"NmpcParams.{name} {match}"):
            settings_from(NmpcParams, {name: value})


def test_a_bad_setpoint_is_refused_when_the_law_is_built():
    for name in ("pid", "lqr"):
        with pytest.raises(ValueError, match="could not be built: setpoint"):
            make_law(name, PARAMS, ActuatorLimits(PAPER_RANGE), 2 * PARAMS.l, PERIOD)


# --- signs and saturation -----------------------------------------------------------------

@pytest.mark.parametrize("name", ["open_loop", "pid", "lqr"])
def test_wind_up_moves_delta_down_to_hold_q(name):
    # The kite still at its 7 m/s trim, the anemometer reads a gust: the laws' feed-forward.
    command = build(name, delta_range=(math.radians(20), math.radians(80))).update(
        measurement(wind=7.3))
    assert command.delta < DELTA_55 - math.radians(5)
    assert not command.saturated


@pytest.mark.parametrize("name", ["pid", "lqr"])
def test_q_below_the_setpoint_makes_the_law_climb(name):
    # 0.5° low in Γ (Q 0.28 m low) in a steady wind: both laws raise δ above the trim at once,
    # the direction in which the equilibrium climbs here (∂Q/∂δ = +2.9 m/rad at 7 m/s, 55°).
    x0 = START.state - np.array([math.radians(0.5), 0, 0, 0])
    wide = (math.radians(20), math.radians(80))
    flight = fly(PARAMS, name, 7.0, 60.0, x0=x0, delta_range=wide)
    assert flight.error[0] < -0.25
    assert flight.delta_command[0] > DELTA_55 + math.radians(1)
    assert sensitivities(PARAMS, trim(PARAMS, SETPOINT, 7.0, ActuatorLimits(wide)))[0] > 0
    if name == "lqr":  # and the state feedback brings it back better than the open loop
        rms = {law: np.sqrt(np.mean(f.error**2)) for law, f in
               (("lqr", flight), ("open_loop", fly(PARAMS, "open_loop", 7.0, 60.0, x0=x0,
                                                   delta_range=wide)))}
        assert rms["lqr"] < 0.9 * rms["open_loop"]
        assert abs(flight.error[-1]) < 1e-3


def _settled(delta, wind, r=1.0):
    eq = useful_equilibrium(PARAMS, delta, wind, r)
    return measurement(wind=wind, gamma=eq.gamma, theta=eq.theta, delta=delta, r=r)


@pytest.mark.parametrize("name", ["open_loop", "pid", "lqr"])
def test_delta_saturates_without_r_and_r_takes_over_when_free(name):
    # 7.5 m/s needs 37.7° at r = 1 m: below the paper's 38.5°. The kite settled on the stop
    # flies 7 cm high, and every law wants to go further. (Each law is reset by its first
    # measurement, so that it sees a steady wind.)
    fixed = build(name).update(_settled(PAPER_RANGE[0], 7.5))
    assert fixed.delta == pytest.approx(PAPER_RANGE[0]) and fixed.delta_saturated
    assert fixed.r == 1.0 and not fixed.r_saturated
    if name == "open_loop":
        return  # the paper's law never moves r
    point = trim(PARAMS, SETPOINT, 7.5, ActuatorLimits(PAPER_RANGE, R_RANGE))
    free = build(name, R_RANGE).update(_settled(point.delta, 7.5, point.r))
    assert not free.saturated
    assert free.delta > PAPER_RANGE[0] and free.r > 1.0  # longer bridle: more δ for the pitch
    beyond = build(name, R_RANGE).update(_settled(PAPER_RANGE[0], 8.0, R_RANGE[1]))
    assert beyond.delta_saturated and beyond.r_saturated and beyond.r == R_RANGE[1]


def test_trim_hands_over_to_r_before_delta_reaches_its_stop():
    limits = ActuatorLimits(PAPER_RANGE, R_RANGE)
    point = trim(PARAMS, SETPOINT, 7.5, limits)
    assert math.degrees(point.delta) == pytest.approx(40.5)  # the 2° margin
    held = useful_equilibrium(PARAMS, point.delta, 7.5, point.r)
    assert PARAMS.l * math.sin(held.gamma) == pytest.approx(SETPOINT, abs=1e-9)
    assert not (point.delta_saturated or point.r_saturated)
    with pytest.raises(ValueError, match="no unstalled pitch"):
        trim(PARAMS, SETPOINT, 6.5, limits)  # 95 m is out of reach below 7 m/s


# --- anti-windup --------------------------------------------------------------------------

def _gust_and_back(t):
    """7 → 7.5 m/s at 30 s, back to 7 m/s at 80 s (5 s ramps): 45 s on δ's lower stop.

    ``fly`` asks for one float a step: min/max, as np.clip on a float costs a tenth of the
    flight.
    """
    return (7.0 + 0.5 * min(max((t - 30.0) / 5.0, 0.0), 1.0)
            - 0.5 * min(max((t - 80.0) / 5.0, 0.0), 1.0))


def _undershoot(gains):
    law = Pid(PARAMS, ActuatorLimits(PAPER_RANGE), SETPOINT, PERIOD, gains)
    # To 120 s, not 150 s: the undershoot's deepest point comes 88 s in with each of the three
    # gains (measured), and 120 s still holds the pendulum's next swing (~29 s) after it.
    flight = fly(PARAMS, law, _gust_and_back, 120.0, delta_range=PAPER_RANGE)
    held = (flight.t > 45) & (flight.t < 80)
    return -np.min(flight.error[flight.t > 80]), flight.error[held], flight.saturated[held]


def test_back_calculation_bounds_the_overshoot_after_a_long_saturation():
    gains = PidGains()
    undershoot, held_error, held_saturated = _undershoot(gains)
    # 3 cm high or more all the hold, and on δ's stop for most of it (the P part lifts δ off
    # while the pendulum swings Q down).
    assert np.all(held_error > 0.03) and held_saturated.mean() > 0.5
    # The bound: in a steady saturation back-calculation settles where K_i e = (c_applied −
    # c)/T_t, so the demand the saturation leaves behind is K_i·e_sat·T_t (m of altitude). When
    # the wind falls back, the law can then undershoot by no more than its feed-forward alone
    # (the same wind, no feedback) plus that leftover.
    feed_forward, _, _ = _undershoot(PidGains(0.0, 0.0, 0.0))
    bound = feed_forward + gains.integral * np.max(held_error) * gains.tracking_time
    assert undershoot <= bound
    # Without it (T_t → ∞) the integral winds up over the 45 s and the kite falls far below.
    wound, _, _ = _undershoot(PidGains(tracking_time=1e9))
    assert wound > 1.2 * bound


# --- gain tables against a fresh linearisation ---------------------------------------------

def test_the_linear_model_is_the_model_jacobian_plus_the_servos():
    limits = ActuatorLimits(PAPER_RANGE, R_RANGE)
    point = trim(PARAMS, SETPOINT, 7.2, limits)
    a, b = linear_model(PARAMS, point, limits)
    assert a.shape == (9, 9) and b.shape == (9, 2)
    np.testing.assert_allclose(a[:4, :4], jacobian(PARAMS, point.state,
                                                   Bridle(point.delta, point.r), 7.2))
    # A small step of the δ command: the nonlinear kite with its servo, integrated finely,
    # against the linear model's exact response (rheonomic δ̇, δ̈ terms included), over the
    # servo's transient and the pitch mode's first swing.
    step, dt = math.radians(0.2), 1e-4
    x, servo = tuple(point.state), [point.delta, 0.0]
    omega, zeta = limits.delta_servo.natural_frequency, limits.delta_servo.damping
    augmented = np.zeros((11, 11))
    augmented[:9, :9], augmented[:9, 9:] = a, b
    nonlinear, linear = [], []
    for i in range(1, 4001):
        accel = omega**2 * (point.delta + step - servo[0]) - 2 * zeta * omega * servo[1]
        samples = [Bridle(servo[0] + servo[1] * s + 0.5 * accel * s * s, point.r,
                          servo[1] + accel * s, accel) for s in (0.0, dt / 2, dt)]
        x = rk4_step(PARAMS, x, dt, tuple(samples), (7.2, 7.2, 7.2))
        servo = [samples[2].delta, samples[2].delta_rate]
        if i % 200 == 0:
            nonlinear.append([*(np.array(x) - point.state), servo[0] - point.delta, servo[1]])
            linear.append((expm(augmented * i * dt) @ np.r_[np.zeros(9), step, 0.0])[:6])
    nonlinear, linear = np.array(nonlinear), np.array(linear)
    relative = np.abs(nonlinear - linear).max(axis=0) / np.abs(linear).max(axis=0)
    assert np.all(relative < 0.02), relative
    assert np.abs(linear[:, 2]).max() > 1e-3  # the pitch really moved


@pytest.mark.parametrize("r_range", [None, R_RANGE])
def test_each_lqr_gain_in_the_table_solves_the_discrete_riccati_equation(r_range):
    limits = ActuatorLimits(PAPER_RANGE, r_range)
    law = Lqr(PARAMS, limits, SETPOINT, PERIOD)
    law.reset(measurement())
    n = len(state_names(limits))
    table = law.table
    assert table is not None
    assert table.flyable[0] < 6.5 and table.flyable[1] >= 7.5
    # The setpoint is held from 7 m/s up; below it would take the kite over the top of the
    # envelope, and the reference is lowered (the row says so).
    assert table.at(7.0)[0][6] == 0.0 and table.at(6.8)[0][6] == 1.0
    weights = LqrWeights()
    for wind in (7.0, 7.3, 7.5):
        row, _, off_table = table.at(wind)
        assert not off_table
        gain = row[8:].reshape(-1, n)
        point = trim(PARAMS, SETPOINT, wind, limits, near=(START.theta, DELTA_55))
        assert row[0] == pytest.approx(point.delta, abs=1e-9)
        # A fresh discretisation and an independent Riccati solver (scipy, not python-control).
        a, b = linear_model(PARAMS, point, limits)
        big = np.zeros((n + b.shape[1],) * 2)
        big[:n, :n], big[:n, n:] = a, b
        phi = expm(big * PERIOD)
        ad, bd = phi[:n, :n], phi[:n, n:]
        q, r = _bryson(limits, point, weights)
        p = solve_discrete_are(ad, bd, q, r)
        expected = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
        np.testing.assert_allclose(gain, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
        assert np.all(np.abs(np.linalg.eigvals(ad - bd @ gain)) < 1.0)
        np.testing.assert_allclose(design_gain(PARAMS, point, limits, PERIOD), gain, rtol=1e-9)


def _bryson(limits, point, w):
    scale = {"gamma": w.altitude / (PARAMS.l * math.cos(point.gamma)),
             "gamma_rate": w.gamma_rate, "theta": w.theta, "theta_rate": w.theta_rate,
             "delta": w.delta, "delta_rate": w.delta_rate, "r": w.r, "r_rate": w.r_rate,
             "altitude_error_integral": w.integral}
    q = np.diag([scale[name] ** -2.0 for name in state_names(limits)])
    commands = [w.delta_command] + ([w.r_command] if limits.r_range else [])
    return q, np.diag(np.array(commands) ** -2.0)


def test_pid_table_holds_the_model_static_sensitivities():
    limits = ActuatorLimits(PAPER_RANGE, R_RANGE)
    law = Pid(PARAMS, limits, SETPOINT, PERIOD)
    law.reset(measurement())
    assert law.table is not None
    for wind in (7.0, 7.5):
        row, _, _ = law.table.at(wind)
        point = trim(PARAMS, SETPOINT, wind, limits)
        h = 1e-5

        def q(delta, r, wind=wind):
            return PARAMS.l * math.sin(useful_equilibrium(PARAMS, delta, wind, r).gamma)

        by_delta = (q(point.delta + h, point.r) - q(point.delta - h, point.r)) / (2 * h)
        by_r = (q(point.delta, point.r + h) - q(point.delta, point.r - h)) / (2 * h)
        assert row[8] == pytest.approx(by_delta, rel=1e-5)
        assert row[9] == pytest.approx(by_r, rel=1e-5)
        assert sensitivities(PARAMS, point) == pytest.approx((row[8], row[9]))
    assert WIND_GRID[1] - WIND_GRID[0] == pytest.approx(0.1)


# --- the shared gain schedule ----------------------------------------------------------------

def test_wind_table_builds_rows_as_the_wind_reaches_them_and_clamps_off_its_rows():
    calls = []

    def build(wind, previous):
        calls.append(wind)
        if wind < 6.95 or wind > 8.05:
            raise ValueError("no row")
        return np.array([wind * wind, 0.0 if previous is None else previous[1] + 1.0])

    table = WindTable(WIND_GRID, 7.02, build)
    assert calls == [7.0]  # a new table costs one row, not the grid
    row, slope, off = table.at(7.05)
    assert not off and calls == [7.0, 7.1]
    assert row[0] == pytest.approx(0.5 * (49.0 + 7.1**2)) and slope[0] == pytest.approx(14.1)
    # Continued outward in order, each row from its neighbour.
    row, _, off = table.at(7.55)
    assert not off and row[1] == pytest.approx(5.5)
    # Off the rows: the nearest edge's, flat, flagged; the search stops at the first gap.
    row, slope, off = table.at(9.3)
    assert off and row[0] == pytest.approx(8.0**2) and not slope.any()
    assert calls.count(8.1) == 1 and 8.2 not in calls
    row, _, off = table.at(3.0)
    assert off and row[0] == pytest.approx(49.0)
    assert table.flyable == (pytest.approx(7.0), pytest.approx(8.0))
    with pytest.raises(ValueError, match="finite"):
        table.at(math.nan)



def test_wind_table_gives_one_wind_what_it_gives_an_array_of_winds():
    # One wind is looked up on floats (the scalar laws' path), an array of them on numpy (the
    # batch laws'): the same rows, slopes and flags, bit for bit, on and off the rows, and on a
    # table of a single row (flat: no slope anywhere).
    def build(wind, previous):
        if wind < 6.95 or wind > 8.05:
            raise ValueError("no row")
        return np.array([wind * wind, math.sin(wind)])

    def single(wind, previous):
        if abs(wind - 7.0) > 0.01:
            raise ValueError("no row")
        return np.array([49.0, 1.0])

    winds = np.array([3.0, 6.96, 7.0, 7.05, 7.33, 7.999, 8.0, 9.3])
    ends = winds < 6.99
    ends[-1] = True  # 3 and 9.3 m/s are off the rows of 7-8 m/s
    for table, off_rows in ((WindTable(WIND_GRID, 7.02, build), ends),
                            (WindTable(WIND_GRID, 7.0, single), winds != 7.0)):
        rows, slopes, offs = table.at(winds)
        assert offs.tolist() == off_rows.tolist()
        assert table.first < table.last or not slopes.any()
        for k, wind in enumerate(winds.tolist()):
            row, slope, off = table.at(wind)
            assert off == offs[k] and isinstance(off, bool)
            np.testing.assert_array_equal(row, rows[k])
            np.testing.assert_array_equal(slope, slopes[k])

def test_wind_table_starts_at_the_nearest_wind_with_a_row_or_says_none_has_one():
    def build(wind, previous):
        if wind < 7.45:
            raise ValueError("too little wind")
        return np.array([wind])

    assert WindTable(WIND_GRID, 7.0, build).at(7.0)[0][0] == pytest.approx(7.5)
    with pytest.raises(ValueError, match=r"no operating point at any W0.*too little wind"):
        WindTable(WIND_GRID, 7.0, lambda wind, previous: build(wind - 99.0, None))


@pytest.mark.parametrize("name", ["pid", "lqr"])
@pytest.mark.parametrize("r_range", [None, R_RANGE])
def test_a_wind_below_the_table_clamps_the_schedule_and_flags_the_command(name, r_range):
    law = build(name, r_range)
    law.reset(measurement())
    below = law.update(measurement(wind=5.0))  # no bridle holds Q at 95 m in 5 m/s
    assert below.off_table and below.delta_saturated
    assert below.r_saturated == (r_range is not None)
    assert PAPER_RANGE[0] <= below.delta <= PAPER_RANGE[1]
    assert math.isfinite(below.r)
    law.update(measurement())  # lqr feeds forward the 40 m/s² of that jump of the wind
    back = law.update(measurement())
    assert not back.off_table and not back.saturated


@pytest.mark.parametrize("name", ["pid", "lqr"])
def test_a_setpoint_change_starts_a_new_table_and_clears_the_integral(name):
    law = build(name, R_RANGE)
    law.reset(measurement())
    old = law.table
    for _ in range(40):
        assert not law.update(measurement(gamma=START.gamma + 1e-4)).saturated
    assert law._integral != 0.0
    law.setpoint = SETPOINT - 1.0
    fresh = build(name, R_RANGE)
    fresh.setpoint = SETPOINT - 1.0
    # The same answers as a law built for the new setpoint, from the same flight: the old
    # integral is gone.
    for _ in range(3):
        assert law.update(measurement()) == fresh.update(measurement())
    assert law.table is not old and law.schedule.setpoint == SETPOINT - 1.0


def test_the_reference_stays_below_the_top_of_the_envelope():
    # At 7 m/s the section-6 setpoint is 1° of pitch below the top: held as it is.
    assert reachable_setpoint(PARAMS, SETPOINT, 7.0) == (SETPOINT, False)
    # At 6.5 m/s no pitch reaches it: the reference is the altitude ENVELOPE_MARGIN below the
    # top, on the low side; on the high side (the Hopf band) the margin is above the top.
    top = envelope_top(PARAMS, 6.5)
    grid = np.linspace(1e-4, PARAMS.alpha_stall - 1e-4, 20001)
    assert top == pytest.approx(grid[np.argmax(line_angle(PARAMS, grid, 6.5))], abs=1e-3)
    for side, near in ((-1.0, None), (1.0, top + 0.1)):
        aim, lowered = reachable_setpoint(PARAMS, SETPOINT, 6.5, near)
        gamma = line_angle(PARAMS, top + side * ENVELOPE_MARGIN, 6.5)
        assert lowered and aim == pytest.approx(PARAMS.l * math.sin(gamma), abs=1e-9)
        assert aim < SETPOINT


@pytest.mark.parametrize("r_range", [None, R_RANGE])
def test_a_command_that_would_trim_past_the_top_is_pulled_back_to_it(r_range):
    law = build("lqr", r_range, delta_range=(math.radians(20), math.radians(80)))
    law.reset(measurement())
    at = law.schedule.at(measurement(wind=6.8))
    assert at.off_table and at.point[3] < at.top
    delta, r, capped = law.schedule.protect(6.8, at, math.radians(80), 1.3 if r_range else 1.0)
    assert capped and at.point[0] < delta < math.radians(80)
    assert abs(float(pitch_balance(PARAMS, at.top, delta, 6.8, r))) < 1e-9
    # A command that trims below the top is left as it is.
    assert law.schedule.protect(6.8, at, float(at.point[0]), float(at.point[1])) == (
        float(at.point[0]), float(at.point[1]), False)
