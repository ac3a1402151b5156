"""One kite in time: the model, the bridle motor and the flight states, stepped by fixed RK4.

No ROS here: the simulator node is a shell over :class:`KiteSimulation`, which owns the state,
advances it with :func:`kite_ros.model.rk4_step` (the scalar path), the
:class:`~kite_ros.actuator.BridleMotor` (δ) and, when r is a control, a reel
(:class:`~kite_ros.actuator.Servo` on :class:`~kite_ros.actuator.ReelParams`), and reports
what the flight is doing. Without a reel r stays at ``params.r``; with a ground winch
(:class:`~kite_ros.winch.Winch`) the line length l follows it, otherwise l stays at ``params.l``.
:meth:`KiteSimulation.advance` takes each step in one straight-line function traced from those
(:func:`_physics_step`): the same floats as :meth:`~KiteSimulation.begin_step` and
:meth:`~KiteSimulation.end_step`, without their calls (a step of the Table 1 kite: 32 → 27 µs of
CPU, 47 → 40 µs with a winch, on a loaded 2-core machine).

Flight states
-------------
``stalled``
    |α| is past the stall angle of the aerodynamic model. The model covers it: reported only.
``line_slack``
    The line tension is negative: the rigid line of the model is pushing, which a real line
    cannot. The model goes on (it has no slack line); reported so that nobody trusts it blindly.
    Reeling in fast, or paying out faster than the kite pulls, can do this with the winch.
``winch_overloaded``
    The drum torque the line asks for is past the winch drive's ``max_torque`` (reported only).
``past_zenith``
    Γ reached 90°, the model's validity limit (the paper's equations assume the kite downwind
    of the anchor), and ``on_ground``: the centre of mass reached z = 0. Both are terminal
    events of :func:`kite_ros.model.simulate`; here they *freeze* the simulation: the state is
    held at the last valid step (before the crossing), time goes on, and :attr:`frozen` says why.
    :meth:`KiteSimulation.reset` starts again from time zero, :meth:`KiteSimulation.restart`
    from the initial state with the clock running on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from kite_ros.actuator import (
    BridleMotor,
    MotorParams,
    ReelParams,
    Servo,
    ServoParams,
    bridle_samples,
    servo_samples,
)
from kite_ros.model import (
    Bridle,
    KiteParams,
    airflow,
    flight_events,
    line_tension,
    rk4_step,
    useful_equilibrium,
)
from kite_ros.model.integrate import TERMINAL_EVENTS
from kite_ros.model.pose import Pose, kite_pose, line_anchor_point
from kite_ros.model.scalar_math import SCALAR, Kernel, traced_kernel
from kite_ros.winch import Winch, WinchParams

__all__ = ["FlightSnapshot", "KiteSimulation"]

State = tuple[float, float, float, float]


@dataclass(frozen=True)
class FlightSnapshot:
    """What the kite is doing at one instant (SI units, radians, frame ``world``).

    Attributes
    ----------
    t
        Simulation time (s) since the start.
    state
        (Γ, Γ̇, θ, θ̇) in rad, rad/s.
    delta, delta_rate
        Applied bridle angle (rad) and its rate (rad/s).
    r, r_rate
        Applied bridle length (m) and its rate (m/s).
    wind
        Wind speed W0 (m/s) the last step used.
    pose
        Centre of mass and attitude of the ``kite`` frame.
    anchor_q
        The confluence point Q (m), where the line meets the bridle.
    altitude
        Height of the centre of mass (m).
    alpha
        Angle of attack (rad).
    tension
        Line tension (N); negative when the line would push.
    stalled, line_slack, past_zenith, on_ground
        The flight states (see the module docstring).
    frozen
        ``"zenith"``, ``"ground"`` or ``"non-finite"`` once the simulation is frozen, else None.
    l, l_rate
        Line length (m) and reel-out speed (m/s) the winch applies (``params.l`` and 0 without).
    winch_power, winch_energy
        Reel-out power T·l̇ (W) now, and the work the winch has taken from the line since the
        start, ∫T·l̇ dt (J; negative when it has put more in than it got back).
    winch_overloaded
        See the module docstring; False without a winch.

    """

    t: float
    state: State
    delta: float
    delta_rate: float
    r: float
    r_rate: float
    wind: float
    pose: Pose
    anchor_q: tuple[float, float, float]
    altitude: float
    alpha: float
    tension: float
    stalled: bool
    line_slack: bool
    past_zenith: bool
    on_ground: bool
    frozen: str | None
    l: float = math.nan
    l_rate: float = 0.0
    winch_power: float = 0.0
    winch_energy: float = 0.0
    winch_overloaded: bool = False

    def flags(self) -> dict[str, bool]:
        """The four flight states by name."""
        return {"stalled": self.stalled, "past_zenith": self.past_zenith,
                "on_ground": self.on_ground, "line_slack": self.line_slack}


class KiteSimulation:
    """The kite, its motor and the clock of the simulation.

    Parameters
    ----------
    params
        Kite parameters.
    motor
        Bridle motor parameters.
    dt
        Physics step (s).
    delta
        Initial bridle angle (rad), within the motor's range; the motor starts at rest on it.
    wind
        Initial wind speed (m/s), for the initial equilibrium.
    state
        Initial state (Γ, Γ̇, θ, θ̇); ``None`` starts at the useful equilibrium of ``delta``,
        ``wind`` and ``params.r`` (``ValueError`` if there is none).
    reel
        The bridle-length reel, or ``None``: r stays at ``params.r``. The reel starts at rest
        on ``params.r``, which must be within its range.
    winch
        The ground winch, or ``None``: l stays at ``params.l``. It starts at rest on
        ``params.l``, which must be within its range.

    """

    def __init__(self, params: KiteParams, motor: MotorParams, dt: float, delta: float,
                 wind: float, state: Sequence[float] | None = None,
                 reel: ReelParams | None = None, winch: WinchParams | None = None) -> None:
        motor.check_step(dt)
        if not motor.delta_min <= delta <= motor.delta_max:
            raise ValueError(
                f"initial bridle angle {math.degrees(delta):g}° is outside the motor's range "
                f"[{math.degrees(motor.delta_min):g}°, {math.degrees(motor.delta_max):g}°]")
        if reel is not None:
            reel.check_step(dt)
            if not reel.r_min <= params.r <= reel.r_max:
                raise ValueError(f"the kite's bridle length r = {params.r:g} m is outside the "
                                 f"reel's range [{reel.r_min:g}, {reel.r_max:g}] m")
        if winch is not None:
            winch.check_step(dt)
            if not winch.l_min <= params.l <= winch.l_max:
                raise ValueError(f"the kite's line length l = {params.l:g} m is outside the "
                                 f"winch's range [{winch.l_min:g}, {winch.l_max:g}] m")
        self.params = params
        self.dt = dt
        self._winch_params = winch
        self._initial = (delta, wind, None if state is None else tuple(state))
        self._motor_params = motor
        self._reel_params = reel
        self.reset()

    def reset(self) -> None:
        """Back to the initial state at time zero, motor at rest, not frozen."""
        self.steps = 0
        self.restart()

    def restart(self) -> None:
        """Back to the initial state, motor at rest, not frozen; the clock runs on."""
        delta, wind, state = self._initial
        if state is None:
            state = tuple(float(v) for v in useful_equilibrium(self.params, delta, wind).state)
        elif len(state) != 4 or not all(math.isfinite(v) for v in state):
            raise ValueError(f"initial state must be 4 finite numbers (Γ, Γ̇, θ, θ̇), got {state}")
        elif not 0.0 < state[0] < math.pi / 2:
            raise ValueError(f"initial line angle must be within (0°, 90°), got "
                             f"{math.degrees(state[0]):g}°")
        self.state: State = tuple(float(v) for v in state)  # type: ignore[assignment]
        self.motor = BridleMotor(self._motor_params, delta)
        #: The r servo; ``None`` when r is fixed at ``params.r``. Command r with its
        #: ``set_command``.
        self.reel = None if self._reel_params is None else Servo(self._reel_params,
                                                                   self.params.r)
        #: The ground winch; ``None`` when l is fixed at ``params.l``. Command l with its
        #: ``set_command``.
        self.winch = None if self._winch_params is None else Winch(self._winch_params,
                                                                     self.params.l)
        self.wind = float(wind)
        self.frozen: str | None = None
        self.winch_energy = 0.0
        self._winch_power = 0.0
        self._bridle = Bridle(delta, self.params.r,
                              l=None if self.winch is None else self.params.l)
        #: The traced step (:func:`_physics_step`) and the parameters it was traced for.
        self._kernel: tuple[tuple[Any, ...], Kernel | None] | None = None

    @property
    def t(self) -> float:
        """Simulation time (s)."""
        return self.steps * self.dt

    @property
    def bridle(self) -> Bridle:
        """The bridle as the motors apply it now: δ, r and their rates."""
        return self._bridle

    def set_motor_params(self, motor: MotorParams) -> None:
        """Change the motor (its state is kept); ``ValueError`` if the step is too long for it."""
        motor.check_step(self.dt)
        self._motor_params = motor
        self.motor.params = motor

    def advance(self, steps: int, wind: float) -> None:
        """Integrate ``steps`` physics steps with the wind held at ``wind`` (m/s).

        Stops early, frozen, when the line reaches the zenith, the kite the ground, or the state
        would become non-finite; time still advances while frozen.
        """
        self.wind = float(wind)
        winds = (self.wind, self.wind, self.wind)
        kernel = self._step_kernel()
        for _ in range(steps):
            if kernel is not None and self.frozen is None and self._fused_step(kernel):
                continue
            bridles = self.begin_step()
            if bridles is not None:
                self.end_step(rk4_step(self.params, self.state, self.dt, bridles, winds),
                              bridles)

    def _step_kernel(self) -> Kernel | None:
        """The traced physics step of this kite and these servos (:func:`_physics_step`)."""
        params, motor = self.params, self.motor.params
        reel = None if self.reel is None else self.reel.params
        winch = None if self.winch is None else self.winch.params
        cached = self._kernel  # by identity: hashing the parameters costs more than a step
        if cached is not None:
            key = cached[0]
            if key[0] is params and key[1] is motor and key[2] is reel and key[3] is winch:
                return cached[1]
        kernel = _physics_step(params, motor, reel, winch)
        self._kernel = ((params, motor, reel, winch), kernel)
        return kernel

    def _fused_step(self, kernel: Kernel) -> bool:
        """One physics step by ``kernel``: :meth:`begin_step` and :meth:`end_step` in one call.

        False, with nothing changed, where the kernel raised (a math domain error of a
        non-finite state, say): the step is then taken the long way, which stops on a
        non-finite state before it evaluates the events, or raises as it always did.
        """
        motor, reel, winch = self.motor, self.reel, self.winch
        try:
            out = kernel(*self.state, motor.position, motor.rate, motor.command,
                         *((self.params.r, 0.0, 0.0) if reel is None else
                           (reel.position, reel.rate, reel.command)),
                         *((0.0, 0.0) if winch is None else
                           (winch.position, winch.rate, winch.command)),
                         self.dt, self.wind)
        except (ArithmeticError, ValueError):
            return False
        self.steps += 1
        motor.position, motor.rate = out[4], out[5]
        if reel is not None:
            reel.position, reel.rate = out[7], out[8]
        if winch is not None:
            winch.position, winch.rate = out[10], out[11]
        x0, x1, x2, x3 = out[0], out[1], out[2], out[3]
        if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)
                and math.isfinite(x3)):
            self.frozen = "non-finite"
            return True
        reason = _first_terminal(out[13:_TENSION])
        if reason is not None:
            self.frozen = reason
            return True
        self._accept((x0, x1, x2, x3),
                     tuple.__new__(Bridle, (out[4], out[7], out[5], out[6], out[8], out[9],
                                            None if winch is None else out[10], out[11],
                                            out[12])),
                     out[_TENSION])
        return True

    def begin_step(self) -> tuple[Bridle, Bridle, Bridle] | None:
        """Start one physics step: the clock moves on and the motors advance.

        Returns the bridle at the step's start, middle and end, or None while frozen. The step
        is finished by :meth:`end_step` with the integrated state (a fleet integrates many
        kites' steps at once between the two).
        """
        self.steps += 1
        if self.frozen is not None:
            return None
        if self.reel is None and self.winch is None:
            return self.motor.step(self.dt, self.params.r)
        fixed = (self.params.r, 0.0, 0.0)
        return bridle_samples(
            self.motor.advance(self.dt),
            (fixed, fixed, fixed) if self.reel is None else self.reel.advance(self.dt),
            None if self.winch is None else self.winch.advance(self.dt))

    def end_step(self, x: Sequence[float], bridles: tuple[Bridle, Bridle, Bridle]) -> None:
        """Finish the step :meth:`begin_step` started: take the end state ``x``, or freeze."""
        reason = self._terminal(x, bridles[2])
        if reason is not None:
            self.frozen = reason
            return
        state = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
        tension = 0.0 if self.winch is None else float(
            line_tension(self.params, state, bridles[2], self.wind, SCALAR))
        self._accept(state, bridles[2], tension)

    def _accept(self, state: tuple[float, float, float, float], bridle: Bridle,
                tension: float) -> None:
        """Take a step's end: the state, the bridle, and with a winch the line's work (N, m/s)."""
        self.state = state
        self._bridle = bridle
        if self.winch is not None:  # the line's work on the drum, by the trapezoid rule
            power = tension * bridle.l_rate
            self.winch_energy += 0.5 * self.dt * (self._winch_power + power)
            self._winch_power = power

    def _terminal(self, x: Sequence[float], bridle: Bridle) -> str | None:
        if not all(math.isfinite(v) for v in x):
            return "non-finite"
        events = flight_events(self.params, x, bridle, self.wind, SCALAR)
        return _first_terminal([events[name] for name in TERMINAL_EVENTS])

    def snapshot(self) -> FlightSnapshot:
        """The current state and everything derived from it."""
        x, bridle, params = self.state, self._bridle, self.params
        gamma, _, theta, _ = x
        if self.frozen is None:
            # The kite is moving with the motor: use its rates in α and the tension.
            _, alpha = airflow(params, x, bridle, self.wind, SCALAR)
            tension = float(line_tension(params, x, bridle, self.wind, SCALAR))
        else:  # held: what the held state would give at rest
            held = Bridle(bridle.delta, bridle.r, l=bridle.l)
            _, alpha = airflow(params, x, held, self.wind, SCALAR)
            tension = float(line_tension(params, x, held, self.wind, SCALAR))
        pose = kite_pose(params, gamma, theta, bridle.delta, bridle.r, bridle.l)
        l = params.l if bridle.l is None else float(bridle.l)
        load = None if self.winch is None or self.frozen is not None else \
            self.winch.load(tension, float(bridle.l_accel))
        return FlightSnapshot(
            t=self.t, state=x, delta=bridle.delta, delta_rate=bridle.delta_rate, r=bridle.r,
            r_rate=bridle.r_rate,
            wind=self.wind, pose=pose, anchor_q=line_anchor_point(params, gamma, l),
            altitude=pose.z, alpha=float(alpha), tension=tension,
            stalled=abs(alpha) > params.alpha_stall, line_slack=tension < 0.0,
            past_zenith=self.frozen == "zenith", on_ground=self.frozen == "ground",
            frozen=self.frozen, l=l, l_rate=0.0 if load is None else float(bridle.l_rate),
            winch_power=0.0 if load is None else load.power, winch_energy=self.winch_energy,
            winch_overloaded=load is not None and load.overloaded)


_TENSION = 13 + len(TERMINAL_EVENTS)
"""Index of the tension in :func:`_physics_step`'s outputs, after the terminal events' values."""


def _first_terminal(values: Sequence[float]) -> str | None:
    """The first of the model's terminal events (as simulate() uses them) whose value is <= 0."""
    for name, value in zip(TERMINAL_EVENTS, values, strict=True):
        if value <= 0.0:
            return name
    return None


def _physics_step(params: KiteParams, motor: ServoParams, reel: ServoParams | None,
                  winch: ServoParams | None) -> Kernel | None:
    """One physics step of :class:`KiteSimulation`, traced into one straight-line function.

    The servo steps (:func:`~kite_ros.actuator.servo_samples`), the bridles they give, RK4
    (:func:`~kite_ros.model.rk4_step`), the flight events at the step's end and, with a
    winch, the line tension there: the functions ``begin_step`` and ``end_step`` call, with
    the same inputs, traced as one (the tracer of :mod:`kite_ros.model.scalar_math`), so the
    same operations on the same floats, without the calls between them.

    Inputs: Γ, Γ̇, θ, θ̇; the motor's position, rate and command; the reel's (or r, ṙ, r̈ of the
    fixed bridle: r, 0, 0); the winch's (or l̇, l̈ of the fixed line: 0, 0); dt (s) and the
    wind (m/s). Outputs: the state at the step's end (4), the motor's, the reel's and the
    line's (position, rate, accel) there (3 each; the fixed ones' inputs without a reel or a
    winch), the zenith and ground events there and the tension (N; 0 without a winch).
    None where the kite cannot be traced (:func:`~kite_ros.model.scalar_math.scalar_kernel`).
    """
    from kite_ros.compiled import CompileError, compiles

    if type(params) is not KiteParams or not compiles(params.aero):
        return None
    arguments = ("g", "dg", "th", "dth", "m_position", "m_rate", "m_command",
                 *(("r", "r_rate", "r_accel") if reel is None else
                   ("r_position", "r_rate", "r_command")),
                 *(("l_rate", "l_accel") if winch is None else
                   ("l_position", "l_rate", "l_command")),
                 "dt", "wind")

    def build(symbol: Any, xp: Any) -> tuple[Any, ...]:
        dt, wind = symbol("dt"), symbol("wind")
        # The samples' types are bridle_samples' floats; here they are traced symbols.
        delta: Any = servo_samples(motor, symbol("m_position"), symbol("m_rate"),
                                   symbol("m_command"), dt, xp)
        r: Any
        if reel is None:
            fixed = (symbol("r"), symbol("r_rate"), symbol("r_accel"))
            r = (fixed, fixed, fixed)
        else:
            r = servo_samples(reel, symbol("r_position"), symbol("r_rate"), symbol("r_command"),
                              dt, xp)
        if winch is None:
            line: Any = (None, symbol("l_rate"), symbol("l_accel"))
            bridles = bridle_samples(delta, r, (line, line, line))
            end = (symbol("l_rate"), symbol("l_rate"), symbol("l_accel"))
        else:
            samples: Any = servo_samples(winch, symbol("l_position"), symbol("l_rate"),
                                    symbol("l_command"), dt, xp)
            bridles = bridle_samples(delta, r, samples)
            end = samples[2]
        x = rk4_step(params, tuple(symbol(v) for v in arguments[:4]), dt, bridles,
                     (wind, wind, wind), xp)
        events = flight_events(params, x, bridles[2], wind, xp)
        tension = 0.0 if winch is None else line_tension(params, x, bridles[2], wind, xp)
        return (*x, *delta[2], *r[2], *end, *(events[name] for name in TERMINAL_EVENTS),
                tension)

    try:
        return traced_kernel(("KiteSimulation step", params, motor, reel, winch), _physics_step,
                             arguments, build)
    except (CompileError, TypeError):  # a model that branches in Python; unhashable params
        return None
