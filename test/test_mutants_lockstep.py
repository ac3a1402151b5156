"""kite_ros.lockstep against the survivors of its mutation run (docs/mutation-testing.md).

Pure and fast: the exact messages, the bounds taken or refused, the buffer's values kept with
their stamps, the Pacer's plans period by period.
"""

from __future__ import annotations

import pytest

from kite_ros.lockstep import (
    NS,
    Pacer,
    PacerConfig,
    Plan,
    TickSamples,
    WindIntake,
    clock_owner_refusal,
)

MS = 1_000_000


# --- clock_owner_refusal, TickSamples, WindIntake ----------------------------------------------

def test_the_clock_refusal_names_the_owners_comma_separated_or_says_none_is_named():
    tail = ("): one clock owner per graph (a sim-mode simulator or a player with clock: true); "
            "use another ROS_DOMAIN_ID, or clock_mode: wall")
    assert clock_owner_refusal(["/a/sim2", "/player", "/_NODE_NAME_UNKNOWN_"], done=True) == (
        "clock_mode: sim, but /clock already has a publisher (/a/sim2, /player" + tail)
    assert clock_owner_refusal(["/_NODE_NAME_UNKNOWN_"], done=True) == (
        "clock_mode: sim, but /clock already has a publisher (a node not yet named" + tail)


def test_a_buffer_of_one_sample_keeps_the_newest():
    samples: TickSamples[str] = TickSamples(1)
    assert samples.add(1, "a") and samples.add(2, "b")
    assert (samples.stamps, samples.for_tick(5), samples.overflowed) == ((2,), (2, "b"), 1)
    for capacity in (0, -3):
        with pytest.raises(ValueError) as caught:
            TickSamples(capacity)
        assert str(caught.value) == f"capacity must be at least 1, got {capacity}"


def test_a_full_buffer_drops_the_oldest_stamp_with_its_own_value():
    samples: TickSamples[str] = TickSamples(2)
    for stamp, value in ((10, "a"), (20, "b"), (30, "c")):
        samples.add(stamp, value)
    assert [samples.for_tick(t) for t in (20, 30)] == [(20, "b"), (30, "c")]


def test_a_period_of_one_ns_still_bounds_the_tick_sample():
    samples: TickSamples[str] = TickSamples(4)
    samples.add(10, "a")
    assert samples.for_tick(10, 1) == (10, "a")
    assert samples.for_tick(11, 1) is None  # stamped at tick − period: too old
    assert samples.for_tick(11) == (10, "a")  # no period: any older one


def test_a_wind_intake_waits_for_no_period_by_default():
    intake = WindIntake()
    assert intake.period_ns == 0
    intake.receive(10, 7.0, 0.0)
    assert intake.ready(10 + 10 * 60 * 1_000_000_000)  # ten minutes on: still the tick's sample



def test_a_wind_intake_takes_no_sample_a_period_or_more_older_than_the_tick():
    intake = WindIntake(20 * MS)
    intake.receive(1000 * MS, 7.0, 0.0)
    assert intake.take(1020 * MS) is None  # ready() would say no: take() does not take it
    assert intake.samples.stamps == (1000 * MS,)
    assert intake.take(1010 * MS) == (7.0, 0.01)


# --- PacerConfig, Pacer ------------------------------------------------------------------------

PERIOD = 20 * MS
START = 1000 * MS
VALUES = {"clock_mode": "sim", "real_time_factor": 0.0, "sim_start_time_s": 1.0,
          "end_time_s": 0.0, "lockstep": False, "lockstep_command": True,
          "lockstep_wind_period_s": 0.0, "lockstep_start_delay_s": 0.5,
          "lockstep_timeout_s": 1.0, "wind_speed": 7.0, "wind_timeout_s": 1.0,
          "stale_wind": "hold"}


def config(period_ns: int = PERIOD, **values) -> PacerConfig:
    return PacerConfig.from_parameters({**VALUES, **values}, period_ns)


def test_the_config_refusals_say_exactly_what_cannot_run():
    for values, message in (
            ({"lockstep": True, "clock_mode": "wall"}, "lockstep needs clock_mode: sim"),
            ({"lockstep": True, "lockstep_command": False},
             "lockstep with lockstep_command false and lockstep_wind_period_s 0 waits for "
             "nothing"),
            ({"lockstep_hold": True}, "lockstep_hold needs lockstep: true")):
        with pytest.raises(ValueError) as caught:
            config(**values)
        assert str(caught.value) == message


def test_the_optional_parameters_default_to_no_command_timeout_held_and_no_hold():
    c = config()
    assert (c.command_timeout_s, c.stale_command, c.lockstep_hold) == (0.0, "hold", False)


def test_a_new_pacer_holds_nothing_and_has_flown_nothing():
    p = Pacer(config(), 0.0, 0)
    assert (p.holding, p.wind_stale, p.command_stale, p.started) == (False, False, False, True)
    assert (p.published, p.timeouts, p.tick_ns) == (0, 0, START)


def test_lockstep_from_sim_time_zero_waits_for_the_first_ticks_command():
    p = Pacer(config(lockstep=True, sim_start_time_s=0.0, lockstep_start_delay_s=0.0), 0.0, 0)
    assert p.on_timer(0.0, (1, 0)).publish and p.tick_ns == 0
    assert p.waiting_for == ("a bridle_angle_cmd/stamped stamped at or after the tick",)
    assert p.on_timer(0.05) == Plan()
    assert [pd.stamp_ns for pd in p.on_command(0, 0.1).periods] == [PERIOD]


def test_a_period_longer_than_the_catch_up_flies_one_a_call_behind_the_wall():
    period = 4 * NS  # MAX_CATCH_UP_S / period rounds to 0: still one period a call
    p = Pacer(config(period, real_time_factor=1.0), 0.0, 0)
    p.on_timer(0.0)
    plan = p.on_timer(12.0)  # three periods due
    assert len(plan.periods) == 1 and p.published == 1
    assert plan.log == [("warning", "cannot keep up with the requested speed: the simulation "
                                    "runs slower")]


def test_the_backlog_counts_a_period_due_exactly_now():
    period = 250 * MS  # binary-exact times: 1.25 s of wall is exactly five periods
    p = Pacer(config(period, real_time_factor=1.0), 0.0, 0)
    p.on_timer(0.0)
    plan = p.on_timer(1.25)  # four a call (MAX_CATCH_UP_S), the fifth due exactly now
    assert len(plan.periods) == 4
    assert plan.log == [("warning", "cannot keep up with the requested speed: the simulation "
                                    "runs slower")]
    assert p.on_timer(1.25).periods == []  # the backlog was dropped: on from now
    # Sim time goes on from the last state: no stamp is skipped.
    assert [pd.stamp_ns for pd in p.on_timer(1.5).periods] == [START + 5 * period]


def test_a_wall_clock_behind_the_wall_skips_in_its_stamps_the_wall_time_dropped():
    period, wall_ns = 250 * MS, 7000 * NS
    p = Pacer(config(period, clock_mode="wall"), 8.0, wall_ns)
    plan = p.on_timer(9.25)  # five periods due, four flown: the fifth is dropped
    assert [pd.stamp_ns for pd in plan.periods] == [wall_ns + k * period for k in (1, 2, 3, 4)]
    assert [pd.stamp_ns for pd in p.on_timer(9.5).periods] == [wall_ns + 1500 * MS]


def test_fresh_commands_and_wind_flag_the_next_periods_false_not_just_falsy():
    p = Pacer(config(command_timeout_s=0.02, wind_timeout_s=0.02), 0.0, 0)
    p.command_received()
    p.on_wind(START, 7.0, 0.0)
    stale = [p.on_timer(0.0).periods[0] for _ in range(3)]  # aged 0, 20 and 40 ms
    assert [(pd.command_stale, pd.wind_stale) for pd in stale] == [(False, False)] * 2 + [
        (True, True)]
    assert p.command_received().log == [("info", "bridle commands are back")]
    assert p.on_wind(START, 7.5, 0.0).log == [("info", "wind messages are back (7.5 m/s)")]
    assert (p.command_stale, p.wind_stale) == (False, False)
    (fresh,) = p.on_timer(0.0).periods
    assert fresh.command_stale is False and fresh.wind_stale is False


def test_a_lockstep_wind_overflow_is_warned_with_its_time():
    p = Pacer(config(lockstep=True, lockstep_wind_period_s=0.02), 0.0, 0)
    capacity = p.intake.samples.capacity
    for k in range(capacity):
        assert p.on_wind(START + k * MS, 7.0, 0.0) == Plan()
    plan = p.on_wind(START + capacity * MS, 7.0, 3.0)
    assert plan.log == [("warning", f"more than {capacity} wind samples ahead of the ticks: "
                                    "dropping the oldest")]
    assert p.on_wind(START + (capacity + 1) * MS, 7.0, 4.0).log == []  # within the throttle


def test_reconfiguring_what_is_not_the_hold_says_nothing_of_it():
    p = Pacer(config(), 0.0, 0)
    assert p.reconfigure(config(end_time_s=5.0), 1.0) == Plan()
    q = Pacer(config(lockstep=True, lockstep_hold=True), 0.0, 0)
    assert q.reconfigure(config(lockstep=True, lockstep_hold=True, lockstep_timeout_s=2.0),
                         1.0) == Plan()


def test_raising_the_end_leaves_the_pacer_not_holding():
    p = Pacer(config(end_time_s=0.02), 0.0, 0)
    assert len(p.on_timer(0.0).periods) == 1 and p.on_timer(0.0).hold and p.holding is True
    plan = p.reconfigure(config(end_time_s=1.0), 1.0)
    assert plan.resume and plan.log == [("info", "end_time_s = 1 s: flying on")]
    assert p.holding is False


def test_commands_and_wind_never_go_stale_without_their_timeouts():
    p = Pacer(config(wind_timeout_s=0.0), 0.0, 0)  # command_timeout_s: 0 by default
    p.command_received()
    p.on_wind(START, 7.5, 0.0)
    periods = [p.on_timer(0.0).periods[0] for _ in range(5)]
    assert [(pd.command_stale, pd.wind_stale, pd.wind) for pd in periods] == [
        (False, False, 7.5)] * 5
    assert not (p.command_stale or p.wind_stale)


# --- the lockstep machine ----------------------------------------------------------------------

LOCKSTEP = {"lockstep": True, "lockstep_wind_period_s": 0.02, "lockstep_start_delay_s": 0.0}


def lockstep(period_ns: int = PERIOD, **values) -> Pacer:
    """A lockstep pacer started at wall time 0 (no start delay)."""
    p = Pacer(config(period_ns, **{**LOCKSTEP, **values}), 0.0, 0)
    assert p.on_timer(0.0, (1, 1)).publish and p.started
    return p


def test_lockstep_holds_at_the_end_time_like_the_other_modes():
    p = lockstep(end_time_s=0.02, lockstep_wind_period_s=0.0)
    assert len(p.on_command(START, 0.01).periods) == 1
    plan = p.on_command(START + PERIOD, 0.02)
    assert plan.hold and plan.periods == [] and p.holding
    assert plan.log == [("info", "end_time_s = 0.02 s reached: holding the state of t = 0.02 s "
                                 "(raise end_time_s to fly on)")]


def test_paced_lockstep_flies_a_tick_answered_exactly_when_it_is_due():
    period = 250 * MS  # at twice real time, due every 0.125 s of wall (binary-exact)
    p = lockstep(period, real_time_factor=2.0, lockstep_wind_period_s=0.0)
    assert p.on_command(START, 0.124).periods == []  # answered, not due
    assert len(p.on_timer(0.125).periods) == 1


def test_a_long_wait_for_both_answers_names_both():
    p = lockstep(lockstep_timeout_s=3600.0)
    plan = p.on_timer(2.0)
    assert plan.log == [("warning", "lockstep: waiting 2.0 s so far for a "
                                    "bridle_angle_cmd/stamped stamped at or after the tick and "
                                    "the tick's wind sample at t = 1.000 s (lockstep_timeout_s = "
                                    "3600 s)")]


def test_the_clock_is_repeated_once_exactly_its_period_has_passed():
    p = lockstep(lockstep_timeout_s=10.0)
    assert not p.on_timer(0.0625).clock
    assert p.on_timer(0.1).clock  # 0.1 − 0.0 = CLOCK_REPEAT_S, exactly
    assert not p.on_timer(0.1625).clock


def test_after_a_time_out_the_clock_repeats_count_from_the_period_flown():
    p = lockstep(lockstep_timeout_s=1.0)
    plan = p.on_timer(1.0)
    assert len(plan.periods) == 1 and p.timeouts == 1
    assert not p.on_timer(1.0625).clock
    assert p.on_timer(1.125).clock


def test_stale_commands_held_say_so_in_full():
    p = Pacer(config(clock_mode="wall", command_timeout_s=0.1), 0.0, 0)
    p.command_received()
    plan = p.on_timer(0.2)
    assert not plan.safe_command
    assert plan.log == [("warning", "no bridle command for 0.1 s: holding the last one")]
