"""A receding-horizon planner on δ, r and the winch: the optimal plan of the winch study, replanned.

No ROS here.

- Every :attr:`PlannerParams.replan` s it solves, from the measured state (Γ, Γ̇, θ, θ̇, δ, δ̇,
  r, ṙ, l, l̇) and the anemometer's wind, the optimal-control problem of
  :func:`kite_ros.analysis.winch_study.gust_bound` over :attr:`PlannerParams.horizon` s: the
  transcription of :mod:`kite_ros.control.shooting` (δ, r and l moved by piecewise-constant
  accelerations within the servos' ranges, speeds and accelerations; tension floor and
  |α| ≤ stall at the nodes, and with :attr:`PlannerParams.between` within the intervals; the
  end at rest in the forecast wind, or on a cycle: the last node equal to the one
  :attr:`PlannerParams.cycle` s before it), minimising the peak
  |Q error| over the horizon plus a mean-square term (the peak alone leaves the plan free
  wherever it is below the peak).
- The wind forecast is causal: the last reading held (``"hold"``), or its least-squares trend
  over the last :attr:`PlannerParams.trend_window` s, bounded, extrapolated for
  :attr:`PlannerParams.trend_horizon` s and then held (``"trend"``).
- It also replans at once when the wind reading leaves the plan's forecast by more than
  :attr:`PlannerParams.replan_wind`; and the cost may pull the plan's terminal cycle toward
  the cruise bridle's rest line in the forecast's last wind (:attr:`PlannerParams.rest_weight`),
  so that in a steady wind it settles at rest.
- Between replans it flies the plan: each control period it commands the plan's δ, r and l at
  the middle of the period with the lead the second-order servo needs to follow it
  (u + 2ζ/ω_n·u̇ + ü/ω_n², clamped to the range). Each solve is warm-started on the previous
  plan shifted (or on the last iterate of a solve that failed); a failed solve keeps the
  previous plan unless its last iterate is within the constraints.
- :class:`PumpingPlanner`: the law with :class:`PumpingPlannerParams`' defaults, which held
  the drop to 5.5 m/s (peak 0.26 m over 200 s, the line paid out to its rest; a causal law)
  on the issue's scenario (``kite-analyze winch --planner``; issue 9).
- The solve is instantaneous in the loop (``fly`` and lockstep); its CPU time is recorded
  (:attr:`Planner.solves`), not real time unless a solve fits the replan period.
"""

from __future__ import annotations

import math
import tempfile
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi
import numpy as np

from kite_ros.control.law import (
    ActuatorLimits,
    Command,
    Measurement,
    check_period,
    check_setpoint,
    settings_from,
)
from kite_ros.control.shooting import add_plan, configure, peak_error, shooting_model, solve
from kite_ros.control.winch_mode import cruise_line
from kite_ros.model import KiteParams

__all__ = ["Planner", "PlannerParams", "PumpingPlanner", "PumpingPlannerParams"]

#: Forecasts of the wind over the horizon; ``"tree"`` plans for both of the others at once.
FORECASTS = ("hold", "trend", "tree")
#: How a plan ends (:attr:`PlannerParams.terminal`).
TERMINALS = ("rest", "cycle")


@dataclass(frozen=True)
class PlannerParams:
    """Horizon, transcription, forecast and solver limits of :class:`Planner`.

    Attributes
    ----------
    horizon
        The plan's length (s); a whole number of intervals.
    interval
        One plan interval (s): one acceleration per servo each.
    substeps
        RK4 steps per interval.
    replan
        Time between solves (s); a whole number of control periods.
    replan_wind
        Replan at once when the wind reading is more than this (m/s) from the wind the plan
        flown forecast for that time (0: only every :attr:`replan` s); the next scheduled
        solve is then :attr:`replan` s later.
    terminal
        How a plan ends: ``"rest"``, at rest in the forecast wind; ``"cycle"``, its last node
        equal to the node :attr:`cycle` s before (every state): a cycle it can repeat in that
        wind. A rest point is a cycle, so ``"cycle"`` allows every plan ``"rest"`` does and a
        kite pumped by the winch besides, which in the drop to 5.5 m/s is the only way to hold
        Q (no rest point there is high enough on the start line).
    cycle
        The terminal cycle's length (s); a whole number of intervals within the horizon.
    forecast
        ``"hold"`` (the last wind reading over the horizon), ``"trend"``, or ``"tree"``: a plan
        for each of the two, their accelerations equal until the next replan (the law flies
        one plan whichever comes), the larger of their peaks minimised.
    trend_window, trend_limit, trend_horizon
        The trend's least-squares window (s), its bound (m/s²) and how long it is extrapolated
        before the wind is held (s).
    tension_floor
        Smallest line tension at the nodes (N).
    stall_margin
        How far below the stall the plan keeps |α| (rad).
    between
        The tension floor and the stall limit also within the intervals, after each RK4
        substep (:func:`~kite_ros.control.shooting.add_plan`); False: at the nodes only.
    peak_weight, error_weight, accel_weight
        Weights of the cost's terms: the peak |Q error| over the horizon (m; 0: no peak term),
        its mean square (1/m), and the mean square of the accelerations, each over its limit.
    rest_weight
        Weight (1/m²) of the line's squared distance from the rest line, summed over the
        terminal cycle's nodes (over the horizon's nodes, as the other terms): the line at
        the cruise bridle's rest point that puts Q on the setpoint in the forecast's last wind
        (h / sin Γ_c(W), the winch mode's target, within the winch's range). Only the end is
        pulled, so the transient is free to reel; the cycles that hold Q alike (a shorter line,
        Γ nearer the zenith, or the kite pumped) are not all as good, and in a steady wind the
        plan settles at rest. 0: no such term.
    penalty
        0: the tension floor and the stall limit are constraints; above 0, an exact penalty on
        passing them (per N and per rad, summed over the nodes): the plan keeps them where it
        can, and a state that cannot still has a plan.
    max_iterations
        IPOPT iterations per solve, at most.
    tolerance
        IPOPT's tolerance.
    barrier
        IPOPT's initial barrier parameter (``mu_init``): small trusts the warm start, larger
        lets a solve move further from it (after a change of wind).
    feasibility
        Largest constraint violation of an iterate that IPOPT did not finish with that is
        still flown (IPOPT's inf_pr, scaled; 0 flies only solved plans).
    jit
        Compile the model to C (CasADi's JIT, a minute of the C compiler when the law is built);
        False: the expanded graph.
    lead
        Command the plan's positions with the servo's lead; False: the positions alone.

    """

    horizon: float = 15.0
    interval: float = 0.1
    substeps: int = 4
    replan: float = 1.0
    replan_wind: float = 0.0
    terminal: str = "rest"
    cycle: float = 1.5
    forecast: str = "hold"
    trend_window: float = 1.0
    trend_limit: float = 0.5
    trend_horizon: float = 2.0
    tension_floor: float = 0.05
    stall_margin: float = 0.0
    between: bool = False
    peak_weight: float = 1.0
    error_weight: float = 1.0
    accel_weight: float = 1e-6
    rest_weight: float = 0.0
    penalty: float = 0.0
    max_iterations: int = 500
    tolerance: float = 1e-6
    barrier: float = 1e-5
    feasibility: float = 1e-4
    jit: bool = True
    lead: bool = True


@dataclass(frozen=True)
class PumpingPlannerParams(PlannerParams):
    """:class:`PlannerParams` with the defaults that held the drop to 5.5 m/s (issue 9).

    Measured in the README's winch section (the issue's scenario, the ramp at 20 s, is
    ``kite-analyze winch --planner``).

    The plan ends on a 3 s cycle (a kite pumped by the winch: no rest point at 5.5 m/s holds Q
    on the start line, so a plan that ends at rest gives the altitude up); the cost mostly
    the mean square of the Q error (the peak alone puts the error at ±peak at many nodes, and
    the drift of the flight from the plan then raises it replan by replan); the tension floor
    (1 N) and the stall limit (2° below) also within the intervals, where the reel's 10 m/s²
    moves the airspeed by 1 m/s. The wind forecast on its trend, and a replan as soon as the
    reading is 0.1 m/s off the plan's forecast: with the wind held and a replan each second the
    ramp moved 0.3 m/s under each plan and the flight's tension fell below the plan's floor
    (the line slack after the ramp at 20 s). The end pulled toward the cruise bridle's rest
    line (``rest_weight``): without it the plans' terminal cycles pumped and shortened the
    line in the steady 7 m/s before the ramp (102.8 → 100.3 m, Γ → 71°), which met the ramp
    in another state; pulled at every node instead (1e-3, the wind held) the transient's
    reeling was held back and the drop's peak was 0.75 m; pulled at the end but with the wind
    held and no event replans, 0.61 m. At 1e-3 and a 0.3 N floor the drop was held over 60 s
    but not 200 s (the kite drifted toward the zenith on a shortening line, slack at 148 s);
    at 1e-2 with a 1 N floor the line is paid out to the rest line and the kite settles there.
    The expanded graph (``jit=False``, 2.6 GB on the 15 s horizon): with the substep checks
    and the model compiled, the first solve had not ended after about 2.5 min of CPU (not
    found why), where the expanded graph's takes 57 s, most of it building the graph, and
    each later one a few seconds.
    """

    terminal: str = "cycle"
    cycle: float = 3.0
    forecast: str = "trend"
    replan_wind: float = 0.1
    rest_weight: float = 1e-2
    tension_floor: float = 1.0
    stall_margin: float = math.radians(2.0)
    between: bool = True
    peak_weight: float = 0.1
    error_weight: float = 10.0
    jit: bool = False


@dataclass(frozen=True)
class _Plan:
    """A solved plan: its start time (s); per scenario, nodes and accelerations; the wind flown.

    Nodes 10 × (n + 1), accelerations 3 × n; the law flies the first scenario's, whose
    forecast wind at the nodes (m/s, n + 1) is ``wind``.
    """

    t: float
    xs: list[np.ndarray]
    accels: list[np.ndarray]
    wind: np.ndarray

    @property
    def x(self) -> np.ndarray:
        """The nodes flown."""
        return self.xs[0]

    @property
    def accel(self) -> np.ndarray:
        """The accelerations flown."""
        return self.accels[0]


class Planner:
    """The receding-horizon planner law (:class:`~kite_ros.control.ControlLaw`) on δ, r and l.

    Parameters
    ----------
    params
        The kite (the plan's model).
    limits
        The motors' and the winch's ranges and servos; ``r_range`` and ``l_range`` are needed.
    setpoint
        Altitude of Q to hold (m).
    period
        Control period (s).
    settings
        :class:`PlannerParams`, or its fields by name.

    Attributes
    ----------
    solves
        One row a solve: ``t`` (s), ``status``, ``cpu_s``, ``iterations``, ``accepted``,
        ``violation`` (the last iterate's constraint violation, IPOPT's inf_pr), the
        plan's ``peak_m`` (its largest |Q error| over the horizon), ``wind`` (m/s, the reading)
        and ``drift`` (the measured state less the previous plan's at that time, 10 values).
    tracking
        One row a control period: t (s) and the measured δ (rad), r (m) and l (m) less the
        plan's at that time.

    """

    #: The settings' dataclass, whose defaults a mapping of ``settings`` goes over.
    Settings: type[PlannerParams] = PlannerParams

    def __init__(self, params: KiteParams, limits: ActuatorLimits, setpoint: float,
                 period: float, settings: PlannerParams | Mapping[str, Any] | None = None
                 ) -> None:
        self.settings = settings if isinstance(settings, PlannerParams) else \
            settings_from(self.Settings, settings or {})
        s = self.settings
        check_period(period)
        if limits.r_range is None or limits.l_range is None:
            raise ValueError("the planner moves δ, r and the winch: limits need r_range and "
                             "l_range")
        check_setpoint(KiteParams(l=max(params.l, limits.l_range[1])), setpoint)
        if s.forecast not in FORECASTS:
            raise ValueError(f"forecast must be one of {', '.join(FORECASTS)}, got "
                             f"{s.forecast!r}")
        self.n = round(s.horizon / s.interval)
        if self.n < 2 or abs(self.n * s.interval - s.horizon) > 1e-9 * s.horizon:
            raise ValueError(f"the horizon ({s.horizon} s) must be at least two whole intervals "
                             f"({s.interval} s)")
        # The nodes' times (s) into a plan, read at every period (the wind check) and solve.
        self._node_times = s.interval * np.arange(self.n + 1)
        self._node_times.flags.writeable = False
        if s.terminal not in TERMINALS:
            raise ValueError(f"terminal must be one of {', '.join(TERMINALS)}, got "
                             f"{s.terminal!r}")
        #: The terminal cycle in intervals (0: the end at rest).
        self.cycle = round(s.cycle / s.interval) if s.terminal == "cycle" else 0
        if s.terminal == "cycle" and (not 1 <= self.cycle <= self.n or
                                      abs(self.cycle * s.interval - s.cycle) > 1e-9 * s.cycle):
            raise ValueError(f"the cycle ({s.cycle} s) must be a whole number of intervals "
                             f"({s.interval} s) within the horizon ({s.horizon} s)")
        self.replan_periods = round(s.replan / period)
        if self.replan_periods < 1 or abs(self.replan_periods * period - s.replan) > 1e-9:
            raise ValueError(f"replan ({s.replan} s) must be a whole number of control periods "
                             f"({period} s)")
        if s.substeps < 1 or s.max_iterations < 1:
            raise ValueError("substeps and max_iterations must be at least 1")
        self.params, self.limits, self.setpoint, self.period = params, limits, setpoint, period
        self.servos = ((limits.delta_servo, limits.delta_range), (limits.r_servo, limits.r_range),
                       (limits.l_servo, limits.l_range))
        # The compiled model's shared objects stay loaded for the law's life.
        self._build = tempfile.TemporaryDirectory(prefix="kite_plan_") if s.jit else None
        model = shooting_model(params, self.n, s.interval, s.substeps,
                               self._build.name if self._build else None)
        self.scenarios = ("hold", "trend") if s.forecast == "tree" else (s.forecast,)
        opti = casadi.Opti()
        self._start, self._setpoint = opti.parameter(10), opti.parameter()
        self._winds = [opti.parameter(1, self.n + 1) for _ in self.scenarios]
        self._rest_lines = [opti.parameter() for _ in self.scenarios]
        self._plans = [add_plan(opti, params, model, self._start, w, self._setpoint,
                                self.servos, s.tension_floor, not self.cycle,
                                params.alpha_stall - s.stall_margin, soft=s.penalty > 0.0,
                                end_cycle=self.cycle, between=s.between)
                       for w in self._winds]
        # The intervals that start before the next replan: flown whichever wind comes.
        shared = min(math.ceil(s.replan / s.interval - 1e-9), self.n)
        for plan in self._plans[1:]:
            opti.subject_to(plan.accels[:, :shared] == self._plans[0].accels[:, :shared])
        self._peak = opti.variable()
        cost: Any = s.peak_weight * self._peak
        for plan, rest_line in zip(self._plans, self._rest_lines, strict=True):
            # Node 0 is the measured state: its error is given, not planned.
            opti.subject_to(opti.bounded(-self._peak, plan.error[:, 1:], self._peak))
            cost += (s.error_weight * casadi.sumsqr(plan.error[:, 1:])
                     + s.rest_weight * casadi.sumsqr(plan.nodes[8, self.n - self.cycle:]
                                                     - rest_line)
                     + s.accel_weight * plan.pull) / (self.n * len(self._plans))
            cost += s.penalty * plan.violation
        opti.minimize(cost)
        configure(opti, {"max_iter": s.max_iterations, "tol": s.tolerance, "mu_init": s.barrier,
                         "bound_push": 1e-8, "bound_frac": 1e-8}, expand=not s.jit)
        self._opti = opti
        self.solves: list[dict[str, Any]] = []
        self.tracking: list[tuple[float, float, float, float]] = []
        self._plan: _Plan | None = None
        self._guess: _Plan | None = None
        self._calls = 0
        self._readings: deque[tuple[float, float]] = deque()

    @property
    def plan(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """The plan flown: its start (s), nodes (10 × (n + 1)) and accelerations (3 × n)."""
        return None if self._plan is None else (self._plan.t, self._plan.x, self._plan.accel)

    def reset(self, measurement: Measurement) -> None:
        """Forget the plan and the wind readings; the next update solves from ``measurement``."""
        self._plan = self._guess = None
        self._calls = 0
        self._readings.clear()

    def update(self, measurement: Measurement) -> Command:
        """The plan's servo commands for the period; a new plan every ``replan`` periods."""
        m = measurement
        if m.line_length is None:
            raise ValueError("the planner commands the winch: the measurement has no line")
        self._readings.append((m.t, m.wind))
        while self._readings[0][0] < m.t - self.settings.trend_window - 1e-9:
            self._readings.popleft()
        if (self._plan is None or self._calls % self.replan_periods == 0
                or self._wind_moved(m)):
            self._solve(m)
            self._calls = 0
        self._calls += 1
        plan = self._plan
        assert plan is not None
        here = self._servo_state(plan, m.t)
        self.tracking.append((m.t, m.delta - here[0][0], m.r - here[1][0],
                              m.line_length - here[2][0]))
        commands, saturated = [], []
        for (u, v, a), (servo, (lo, hi)) in zip(self._servo_state(plan, m.t + 0.5 * self.period),
                                                self.servos, strict=True):
            w = servo.natural_frequency
            ref = u + (2.0 * servo.damping * v / w + a / w ** 2 if self.settings.lead else 0.0)
            commands.append(min(max(ref, lo), hi))
            saturated.append(not lo <= ref <= hi)
        return Command(commands[0], commands[1], saturated[0], saturated[1],
                       line_length=commands[2], line_saturated=saturated[2])

    def _wind_moved(self, m: Measurement) -> bool:
        """The reading is more than :attr:`PlannerParams.replan_wind` from the plan's wind."""
        plan, threshold = self._plan, self.settings.replan_wind
        if plan is None or threshold <= 0.0:
            return False
        flown = float(np.interp(m.t - plan.t, self._node_times, plan.wind))
        return abs(m.wind - flown) > threshold

    def rest_line(self, wind: float, line: float) -> float:
        """The line (m) that puts Q on the setpoint at the cruise bridle's rest in ``wind`` (m/s).

        Within the winch's range; ``line`` (m, the measured one: no pull) where the kite has
        no rest point at that bridle.
        """
        lo, hi = self.limits.l_range  # type: ignore[misc]
        try:
            return min(max(cruise_line(self.params, self.setpoint, wind), lo), hi)
        except ValueError:
            return line

    def _age(self, start: float, times: Any) -> np.ndarray:
        """Times (s) into a plan that starts at ``start``; past its end, in its terminal cycle.

        At rest, the end (the plan is held there); on a cycle, the cycle's time (the plan is
        its last cycle repeated).
        """
        end = self.n * self.settings.interval
        age = np.maximum(np.asarray(times, dtype=float) - start, 0.0)
        if self.cycle:
            cycle = self.cycle * self.settings.interval
            age = np.where(age > end, end - cycle + np.mod(age - end, cycle), age)
        return np.minimum(age, end)

    def _servo_state(self, plan: _Plan, t: float) -> list[tuple[float, float, float]]:
        """Position, speed and acceleration of δ, r and l in ``plan`` at ``t``."""
        s = self.settings
        tau = float(self._age(plan.t, t))
        k = min(int(tau / s.interval), self.n - 1)
        h = tau - k * s.interval
        if not self.cycle and t - plan.t >= self.n * s.interval:  # past the end: at rest there
            return [(float(plan.x[4 + 2 * i, -1]), 0.0, 0.0) for i in range(3)]
        out = []
        for i in range(3):
            u, v, a = plan.x[4 + 2 * i, k], plan.x[5 + 2 * i, k], plan.accel[i, k]
            out.append((float(u + v * h + 0.5 * a * h * h), float(v + a * h), float(a)))
        return out

    def forecast(self, kind: str) -> np.ndarray:
        """The wind (m/s) at the plan's nodes from the readings, ``"hold"`` or ``"trend"``."""
        s = self.settings
        times, winds = (np.array(v) for v in zip(*self._readings, strict=True))
        slope = 0.0
        if kind == "trend" and times.size >= 2 and np.ptp(times) > 0:
            slope = float(np.clip(np.polyfit(times - times[-1], winds, 1)[0], -s.trend_limit,
                                  s.trend_limit))
        return winds[-1] + slope * np.minimum(self._node_times, s.trend_horizon)

    def _shifted(self, x: np.ndarray, start: float, times: np.ndarray) -> np.ndarray:
        """Nodes ``x`` of a plan that starts at ``start`` (s) at ``times``.

        Past its end, held (at rest) or its last cycle repeated.
        """
        ages = self._age(start, times)
        return np.array([np.interp(ages, self._node_times, row) for row in x])

    def _solve(self, m: Measurement) -> None:
        """A new plan from the measured state, warm-started on the previous one shifted."""
        s = self.settings
        assert m.line_length is not None
        x = np.array([m.gamma, m.gamma_rate, m.theta, m.theta_rate, m.delta, m.delta_rate, m.r,
                      m.r_rate, m.line_length, m.line_rate])
        # The servos brake within their limits; a rounding past one would make the start
        # infeasible.
        for i, (servo, (lo, hi)) in enumerate(self.servos):
            x[4 + 2 * i] = min(max(x[4 + 2 * i], lo), hi)
            x[5 + 2 * i] = min(max(x[5 + 2 * i], -servo.rate_limit), servo.rate_limit)
        times = m.t + self._node_times
        flown, old = self._plan, self._guess
        opti = self._opti
        opti.set_value(self._start, x)
        opti.set_value(self._setpoint, self.setpoint)
        drift = (np.full(10, math.nan) if flown is None
                 else x - self._shifted(flown.x, flown.t, times)[:, 0])
        guessed, forecasts = [], []
        for i, (kind, winds, rest_line, (nodes, accels, *_)) in enumerate(
                zip(self.scenarios, self._winds, self._rest_lines, self._plans, strict=True)):
            forecasts.append(self.forecast(kind))
            opti.set_value(winds, forecasts[-1][None, :])
            opti.set_value(rest_line, self.rest_line(float(forecasts[-1][-1]), x[8]))
            if old is None:
                guess_x = np.tile(x[:, None], (1, self.n + 1))
                guess_a = np.zeros((3, self.n))
            else:
                guess_x = self._shifted(old.xs[i], old.t, times)
                # The accelerations of the intervals flown at those times; at rest past the end.
                ages = self._age(old.t, times[:-1] + 0.5 * s.interval)
                k = np.minimum((ages / s.interval).astype(int), self.n - 1)
                past = (self.cycle == 0) & (times[:-1] + 0.5 * s.interval - old.t
                                            >= self.n * s.interval)
                guess_a = np.where(past, 0.0, old.accels[i][:, k])
                guess_x[:, 0] = x
            opti.set_initial(nodes, guess_x)
            opti.set_initial(accels, guess_a)
            guessed.append(peak_error(guess_x, self.setpoint, first=1))
        opti.set_initial(self._peak, max(guessed))
        solution, status, cpu, iterations = solve(opti)
        stats = solution.stats()
        # IPOPT's own reason; an iterate within the constraints is a plan the kite can fly,
        # if not the best one.
        violation = float(stats["iterations"]["inf_pr"][-1]) if iterations else math.inf
        feasible = violation <= s.feasibility
        if status.startswith("failed"):
            status = f"failed: {stats['return_status']}" + (", feasible" if feasible else "")
        accepted = not status.startswith("failed") or feasible or flown is None
        xs = [np.asarray(solution.value(p.nodes)) for p in self._plans]
        accels = [np.asarray(solution.value(p.accels)).reshape(3, self.n) for p in self._plans]
        # The next solve goes on from this one's last iterate, flown or not: IPOPT's
        # iterations add up over the replans where one solve is too few.
        self._guess = _Plan(m.t, xs, accels, forecasts[0])
        peak = math.nan
        if accepted:
            self._plan = self._guess
            peak = max(peak_error(nodes, self.setpoint, first=1) for nodes in xs)
        self.solves.append({"t": m.t, "status": status, "cpu_s": cpu, "iterations": iterations,
                            "accepted": accepted, "violation": violation, "peak_m": peak,
                            "wind": m.wind,
                            "drift": drift})


class PumpingPlanner(Planner):
    """:class:`Planner` with :class:`PumpingPlannerParams`' defaults: the law for the drop.

    In the controller node as ``law:=kite_ros.control.planner:PumpingPlanner``; its settings by
    name go over those defaults.
    """

    Settings = PumpingPlannerParams
