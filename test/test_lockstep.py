"""kite_ros.lockstep without ROS: the tick buffer, the shared wind intake, the simulator's Pacer."""

from __future__ import annotations

import re
from types import SimpleNamespace

import pytest

from kite_ros.lockstep import (
    LOCKSTEP_MATCH_WAIT_S,
    LOCKSTEP_POLL_S,
    LOCKSTEP_WAIT_WARNING_S,
    MAX_CATCH_UP_S,
    NS,
    RECORDER_LAG,
    WARNING_PERIOD_S,
    Pacer,
    PacerConfig,
    Plan,
    SimTimer,
    TickSamples,
    WindIntake,
    clock_owner_refusal,
    stamp_ns,
)

MS = 1_000_000


def test_empty_buffer_has_no_sample_for_any_tick():
    samples: TickSamples[float] = TickSamples(10)
    assert len(samples) == 0
    assert samples.for_tick(100 * MS) is None
    assert samples.for_tick(100 * MS, 50 * MS) is None
    assert not samples.has_newer(0)
    assert samples.release_before(100 * MS) == 0


def test_the_tick_gets_the_newest_sample_at_or_before_it_even_with_later_ones_held():
    samples: TickSamples[float] = TickSamples(10)
    for stamp, value in ((150, 7.5), (50, 7.0), (100, 7.25), (200, 7.75)):  # out of order
        assert samples.add(stamp * MS, value)
    assert samples.stamps == (50 * MS, 100 * MS, 150 * MS, 200 * MS)
    assert samples.for_tick(100 * MS) == (100 * MS, 7.25)  # stamped at the tick
    assert samples.for_tick(120 * MS) == (100 * MS, 7.25)  # the newest before it
    assert samples.for_tick(10_000 * MS) == (200 * MS, 7.75)
    assert samples.for_tick(49 * MS) is None  # only newer ones
    assert samples.has_newer(49 * MS) and samples.has_newer(150 * MS)
    assert not samples.has_newer(200 * MS)


def test_with_a_period_the_sample_must_be_stamped_after_the_tick_minus_it():
    samples: TickSamples[str] = TickSamples(10)
    samples.add(100 * MS, "a")
    assert samples.for_tick(100 * MS, 50 * MS) == (100 * MS, "a")
    assert samples.for_tick(149 * MS, 50 * MS) == (100 * MS, "a")
    assert samples.for_tick(150 * MS, 50 * MS) is None  # exactly one period old: too old
    assert samples.for_tick(150 * MS, 0) == (100 * MS, "a")  # 0: however old
    assert samples.for_tick(150 * MS, -1) == (100 * MS, "a")


def test_a_duplicate_stamp_is_ignored_and_keeps_the_first_value():
    samples: TickSamples[float] = TickSamples(10)
    assert samples.add(100 * MS, 7.0)
    assert not samples.add(100 * MS, 9.0)
    assert len(samples) == 1
    assert samples.for_tick(100 * MS) == (100 * MS, 7.0)


def test_past_capacity_the_oldest_is_dropped_and_counted():
    samples: TickSamples[int] = TickSamples(3)
    for stamp in (1, 2, 3):
        assert samples.add(stamp, stamp)
    assert samples.overflowed == 0
    assert samples.add(4, 4)  # kept; the oldest goes
    assert samples.overflowed == 1
    assert samples.stamps == (2, 3, 4)
    assert samples.for_tick(1) is None
    assert samples.add(0, 0)  # older than all: kept, and the oldest (itself) dropped
    assert samples.overflowed == 2
    assert samples.stamps == (2, 3, 4)


def test_release_before_drops_the_older_samples_only():
    samples: TickSamples[int] = TickSamples(10)
    for stamp in (10, 20, 30, 40):
        samples.add(stamp, stamp)
    assert samples.release_before(30) == 2
    assert samples.stamps == (30, 40)
    assert samples.for_tick(35) == (30, 30)  # the released-at sample still serves its tick
    assert samples.release_before(30) == 0
    assert samples.release_before(1000) == 2
    assert len(samples) == 0
    assert samples.add(20, 20)  # a stamp released before is not a duplicate any more


def test_capacity_must_be_positive():
    with pytest.raises(ValueError, match="capacity"):
        TickSamples(0)


# WindIntake and stamp_ns -----------------------------------------------------------------------


def test_stamp_ns_reads_a_time_message():
    assert stamp_ns(SimpleNamespace(sec=3, nanosec=250_000_000)) == 3_250_000_000


def test_wind_intake_takes_the_ticks_sample_with_its_age_and_releases_older_ones():
    intake = WindIntake(20 * MS)
    for stamp, speed in ((990, 7.0), (1005, 7.25), (1030, 7.5)):
        assert intake.receive(stamp * MS, speed, 0.0) == (True, None)
    assert intake.ready(1010 * MS) and not intake.ready(1050 * MS)  # 1030: a period old
    assert intake.take(1010 * MS) == (7.25, 0.005)
    assert intake.samples.stamps == (1005 * MS, 1030 * MS)
    assert intake.has_newer(1010 * MS) and not intake.has_newer(1030 * MS)
    assert intake.take(1000 * MS) is None  # only 1005 and 1030 left: none at or before


def test_wind_intake_ignores_a_duplicate_and_throttles_the_overflow_warning():
    intake = WindIntake(capacity=2)
    assert intake.receive(1, 7.0, 0.0) == (True, None)
    assert intake.receive(1, 9.0, 0.0) == (False, None)  # re-sent while sim time stood still
    assert intake.take(1) == (7.0, 0.0)
    assert intake.receive(2, 7.0, 0.0) == (True, None)
    kept, warning = intake.receive(3, 7.0, 10.0)
    assert kept and warning == "more than 2 wind samples ahead of the ticks: dropping the oldest"
    assert intake.receive(4, 7.0, 10.0 + WARNING_PERIOD_S / 2) == (True, None)  # throttled
    assert intake.receive(5, 7.0, 10.0 + WARNING_PERIOD_S)[1] == warning
    assert intake.samples.overflowed == 3


# Pacer -----------------------------------------------------------------------------------------

PERIOD = 20 * MS
START = 1000 * MS  # sim_start_time_s = 1 s
VALUES = {"clock_mode": "sim", "real_time_factor": 0.0, "sim_start_time_s": 1.0,
          "end_time_s": 0.0, "lockstep": False, "lockstep_command": True,
          "lockstep_wind_period_s": 0.0, "lockstep_start_delay_s": 0.5,
          "lockstep_timeout_s": 1.0, "wind_speed": 7.0, "wind_timeout_s": 1.0,
          "stale_wind": "hold"}


def pacer(now: float = 0.0, wall_ns: int = 0, **values) -> Pacer:
    return Pacer(PacerConfig.from_parameters({**VALUES, **values}, PERIOD), now, wall_ns)


def stamps(plan: Plan) -> list[int]:
    return [p.stamp_ns for p in plan.periods]


def logged(plan: Plan, text: str) -> bool:
    return any(text in line for _, line in plan.log)


def test_config_from_parameters_refuses_what_cannot_run():
    config = PacerConfig.from_parameters(VALUES, PERIOD)
    assert (config.sim_start_ns, config.period_ns, config.speed) == (START, PERIOD, 0.0)
    for values, message in (({"lockstep": True, "clock_mode": "wall"}, "needs clock_mode: sim"),
                            ({"lockstep": True, "lockstep_command": False}, "waits for nothing"),
                            ({"clock_mode": "warp"}, "clock_mode must be one of wall | sim"),
                            ({"stale_wind": "forget"}, "stale_wind must be one of")):
        with pytest.raises(ValueError, match=message):
            PacerConfig.from_parameters({**VALUES, **values}, PERIOD)


def test_timer_period_per_mode():
    def timer(**values) -> float:
        return PacerConfig.from_parameters({**VALUES, **values}, PERIOD).timer_period_s

    assert timer(clock_mode="wall", real_time_factor=5.0) == 0.02  # the wall ignores the factor
    assert timer(real_time_factor=4.0) == 0.005
    assert timer() == 0.0  # as fast as possible
    assert timer(lockstep=True) == LOCKSTEP_POLL_S


def test_as_fast_as_possible_flies_one_period_per_call_on_the_sim_clock():
    p = pacer()
    assert p.started and p.tick_ns == START
    plans = [p.on_timer(float(k)) for k in range(3)]
    assert [stamps(plan) for plan in plans] == [[START + PERIOD], [START + 2 * PERIOD],
                                                [START + 3 * PERIOD]]
    assert [plan.periods[0].index for plan in plans] == [1, 2, 3]
    assert plans[0].periods[0].wind == 7.0 and not plans[0].periods[0].wind_stale


def test_pacing_at_a_factor_counts_from_the_first_call_and_drops_a_large_backlog():
    p = pacer(real_time_factor=10.0)
    assert stamps(p.on_timer(100.0)) == []  # the first call is the start: start-up is no lag
    plan = p.on_timer(100.01)  # 0.1 s of sim time: five periods
    assert stamps(plan) == [START + k * PERIOD for k in range(1, 6)]
    assert stamps(p.on_timer(100.01)) == []  # never ahead of the wall
    # 10 s behind: at most MAX_CATCH_UP_S of sim time per call, then the backlog goes.
    plan = p.on_timer(101.01)
    assert len(plan.periods) == round(MAX_CATCH_UP_S * NS / PERIOD)
    assert logged(plan, "cannot keep up with the requested speed")
    published = p.published
    assert len(p.on_timer(101.01 + 0.003).periods) == 1  # on from now, no burst
    assert p.published == published + 1
    plan = p.on_timer(101.01 + 1.1)  # behind again, within the warning's throttle
    assert plan.periods and not plan.log


def test_wall_clock_stamps_are_wall_time_from_the_start():
    wall_ns = 1_700_000_000 * NS
    p = pacer(now=50.0, wall_ns=wall_ns, clock_mode="wall", real_time_factor=3.0)
    assert p.on_timer(50.0).periods == []
    assert stamps(p.on_timer(50.05)) == [wall_ns + PERIOD, wall_ns + 2 * PERIOD]


def test_end_time_holds_the_last_tick_before_it_and_raising_it_flies_on():
    p = pacer(end_time_s=0.05)
    plans = [p.on_timer(float(k)) for k in range(3)]
    assert [stamps(plan) for plan in plans[:2]] == [[START + PERIOD], [START + 2 * PERIOD]]
    assert plans[2].periods == [] and plans[2].hold and p.holding
    assert plans[2].log == [("info", "end_time_s = 0.05 s reached: holding the state of "
                                     "t = 0.04 s (raise end_time_s to fly on)")]
    again = p.on_timer(3.0)  # a timer call already queued: nothing, and said once
    assert again.periods == [] and not again.hold and not again.log
    lower = p.reconfigure(PacerConfig.from_parameters({**VALUES, "end_time_s": 0.055}, PERIOD),
                          4.0)
    assert not lower.resume and p.holding  # still before the next tick: still held
    plan = p.reconfigure(PacerConfig.from_parameters({**VALUES, "end_time_s": 0.1}, PERIOD), 5.0)
    assert plan.resume and not p.holding and logged(plan, "end_time_s = 0.1 s: flying on")
    flown = [p.on_timer(6.0 + k) for k in range(4)]
    assert [stamps(f) for f in flown[:3]] == [[START + k * PERIOD] for k in (3, 4, 5)]
    assert flown[3].hold and logged(flown[3], "holding the state of t = 0.1 s")


def test_raising_the_end_on_a_paced_clock_flies_on_without_a_backlog():
    p = pacer(real_time_factor=10.0, end_time_s=0.1)
    p.on_timer(0.0)
    plan = p.on_timer(0.02)  # 0.2 s due: five periods to the end, then the hold
    assert len(plan.periods) == 5 and plan.hold
    plan = p.reconfigure(PacerConfig.from_parameters(
        {**VALUES, "real_time_factor": 10.0, "end_time_s": 1.0}, PERIOD), 10.0)
    assert plan.resume
    assert stamps(p.on_timer(10.0)) == []  # 10 s of wall in the hold are not owed
    assert len(p.on_timer(10.005).periods) == 2
    assert not logged(p.on_timer(10.007), "cannot keep up")


def test_end_time_on_the_wall_clock_skips_the_hold_in_the_stamps():
    wall_ns = 5000 * NS
    p = pacer(now=0.0, wall_ns=wall_ns, clock_mode="wall", end_time_s=0.1)
    plan = p.on_timer(0.2)
    assert len(plan.periods) == 5 and plan.hold
    plan = p.reconfigure(PacerConfig.from_parameters(
        {**VALUES, "clock_mode": "wall", "end_time_s": 0.2}, PERIOD), 1.5)
    assert plan.resume
    # At 1.52 s of wall time the next state is stamped 1.52 s after the start, not 0.12 s.
    assert stamps(p.on_timer(1.52)) == [wall_ns + 1520 * MS]


LOCKSTEP = {"lockstep": True, "lockstep_wind_period_s": 0.02}


def started_lockstep(**values) -> tuple[Pacer, float]:
    """A lockstep pacer past its start; the wall time (s) of the start."""
    p = pacer(**{**LOCKSTEP, **values})
    assert not p.started
    assert p.on_timer(0.0, (0, 0)) == Plan()
    assert p.on_timer(0.25, (0, 1)) == Plan()  # the controller is not there yet
    assert p.on_timer(0.5, (1, 1)) == Plan()  # both are: wait lockstep_start_delay_s
    assert p.on_command(START - PERIOD, 0.6) == Plan()  # only the timer starts the run
    assert p.on_timer(0.75, (1, 1)) == Plan()
    plan = p.on_timer(1.0, (1, 1))
    assert plan.publish and plan.periods == [] and p.started and p.tick_ns == START
    assert plan.log == [("info", "lockstep: answering nodes found, starting")]
    return p, 1.0


def test_lockstep_hold_keeps_the_first_tick_until_released():
    held = {**VALUES, **LOCKSTEP, "lockstep_hold": True}
    p = pacer(**{**LOCKSTEP, "lockstep_hold": True})
    plan = p.on_timer(0.0, (1, 1))
    assert plan.log == [("info", "lockstep: holding the first tick until lockstep_hold is set "
                                 "false")] and not plan.publish
    assert p.on_timer(90.0, (1, 1)) == Plan()  # held however long: no start of its own
    assert not p.started
    plan = p.reconfigure(PacerConfig.from_parameters({**held, "lockstep_hold": False}, PERIOD),
                         100.0)
    assert plan.log == [("info", "lockstep: the hold is released (lockstep_hold = false); "
                                 "starting once the answering nodes are in")]
    assert p.on_timer(100.0, (1, 1)) == Plan()  # the start delay counts from the release
    assert p.on_timer(100.25, (1, 1)) == Plan()
    plan = p.on_timer(100.5, (1, 1))
    assert plan.publish and p.started and p.tick_ns == START
    # Holding again once started holds nothing, and says so.
    plan = p.reconfigure(PacerConfig.from_parameters(held, PERIOD), 101.0)
    assert plan.log == [("warning", "lockstep_hold = True: the run has started, there is no "
                                    "first tick to hold")]
    assert p.on_command(START, 101.0).periods == []
    assert stamps(p.on_wind(START, 7.0, 101.0)) == [START + PERIOD]  # it flies on


def test_lockstep_waits_for_its_writers_to_match_every_subscriber_in_the_graph():
    # The recorder's subscription in the graph is not yet a match on the simulator's writers:
    # the samples published before the match would be lost (seen: a bag without its first 43
    # ticks when the gate opened as soon as the graph showed the recorder).
    p = pacer(**LOCKSTEP, lockstep_start_delay_s=0.0)
    assert p.on_timer(0.0, (1, 1), unmatched=lambda _expected: 2) == Plan()
    assert p.on_timer(1.0, (1, 1), unmatched=lambda _expected: 1) == Plan()
    plan = p.on_timer(1.05, (1, 1), unmatched=lambda _expected: 0)
    assert plan.publish and p.started
    assert plan.log == [("info", "lockstep: answering nodes found, starting")]
    # A subscription that never matches (incompatible QoS) delays the start by the bound only.
    p = pacer(**LOCKSTEP, lockstep_start_delay_s=0.0)
    assert p.on_timer(10.0, (1, 1), unmatched=lambda _expected: 1) == Plan()
    assert p.on_timer(10.0 + LOCKSTEP_MATCH_WAIT_S - 0.01, (1, 1),
                      unmatched=lambda _expected: 1) == Plan()
    plan = p.on_timer(10.0 + LOCKSTEP_MATCH_WAIT_S, (1, 1), unmatched=lambda _expected: 1)
    assert plan.publish and p.started
    assert plan.log == [("warning", "lockstep: answering nodes found, starting with 1 "
                                    "subscription(s) in the graph not matched after 5.0 s")]


def test_lockstep_subscriptions_are_topic_count_pairs():
    held = {**VALUES, **LOCKSTEP, "lockstep_hold": True}
    config = PacerConfig.from_parameters(
        {**held, "lockstep_subscriptions": ["/pose=2", "/kite1/pose=0", "/clock=13"]}, PERIOD)
    assert config.lockstep_subscriptions == {"/pose": 2, "/kite1/pose": 0, "/clock": 13}
    assert PacerConfig.from_parameters(held, PERIOD).lockstep_subscriptions == {}
    # The Pacer hands its counts to the node's check, once the run could start otherwise.
    p = Pacer(PacerConfig.from_parameters({**held, "lockstep_hold": False,
                                           "lockstep_start_delay_s": 0.0,
                                           "lockstep_subscriptions": ["/pose=2"]}, PERIOD),
              0.0, 0)
    asked = []
    assert p.on_timer(0.0, (1, 1), unmatched=lambda expected: asked.append(expected) or 1) \
        == Plan()
    assert asked == [{"/pose": 2}]
    # "/pose=1=2": a count of "1=2" (the first "=" splits; a topic name holds no "=").
    for entry in ("pose=1", "/pose", "/pose=", "/pose=-1", "/pose=1.5", "=1", "/pose=1=2"):
        with pytest.raises(ValueError, match=re.escape(
                f"lockstep_subscriptions: {entry!r} is not TOPIC=COUNT (an absolute topic name "
                "and a count of 0 or more)")):
            PacerConfig.from_parameters({**held, "lockstep_subscriptions": [entry]}, PERIOD)
    with pytest.raises(ValueError, match="lockstep_subscriptions: /pose is given twice"):
        PacerConfig.from_parameters({**held, "lockstep_subscriptions": ["/pose=1", "/pose=2"]},
                                    PERIOD)


def test_lockstep_hold_needs_lockstep():
    with pytest.raises(ValueError, match="lockstep_hold needs lockstep"):
        pacer(lockstep_hold=True)


def test_lockstep_waits_for_the_command_and_the_ticks_wind_sample():
    p, t = started_lockstep()
    assert p.on_timer(t + 0.01).periods == []
    assert p.on_command(START, t + 0.02).periods == []  # the command is in, the wind is not
    plan = p.on_wind(START - 5 * MS, 7.5, t + 0.03)
    assert stamps(plan) == [START + PERIOD] and plan.periods[0].wind == 7.5
    # A sample ahead of its tick waits for it; the tick flies with its own sample.
    tick = START + PERIOD
    assert p.on_wind(tick + PERIOD, 8.0, t + 0.04).periods == []
    assert p.on_command(tick, t + 0.05).periods == []  # 995 ms is too old for the 1.02 s tick
    plan = p.on_wind(tick, 7.75, t + 0.06)
    assert [pd.wind for pd in plan.periods] == [7.75]
    # A re-sent stamp is ignored: the tick at 1.04 s flies the 8.0 m/s first received.
    assert p.on_wind(tick + PERIOD, 9.0, t + 0.07) == Plan()
    assert [pd.wind for pd in p.on_command(tick + PERIOD, t + 0.08).periods] == [8.0]
    assert p.timeouts == 0


def test_lockstep_recorder_holds_the_loop_at_most_recorder_lag_ticks_ahead_of_the_bag():
    # A recorder process that lags loses what its writers' histories no longer hold: the loop
    # waits for its acknowledgements instead, pipelined (none while it keeps up).
    with pytest.raises(ValueError, match="lockstep_recorder needs lockstep"):
        pacer(lockstep_recorder="/recorder/recorded")
    p = pacer(**{**LOCKSTEP, "lockstep_wind_period_s": 0.0}, lockstep_start_delay_s=0.0,
              lockstep_recorder="/recorder/recorded")
    assert p.on_timer(0.0, (1, 0)) == Plan()  # no recorder yet
    assert p.on_timer(0.0, (1, 0, 0)) == Plan()
    assert p.on_timer(0.1, (1, 0, 1)).publish and p.started
    for k in range(RECORDER_LAG):  # the recorder says nothing: the loop runs ahead of it
        assert stamps(p.on_command(START + k * PERIOD, 1.0)) == [START + (k + 1) * PERIOD]
    assert p.on_command(START + RECORDER_LAG * PERIOD, 1.0).periods == []
    assert p.waiting_for == ("the recorder's acknowledgement of t = 1.000 s on "
                             "/recorder/recorded",)
    assert p.on_recorded(START - PERIOD, 1.1).periods == []  # not far enough
    assert stamps(p.on_recorded(START, 1.2)) == [START + (RECORDER_LAG + 1) * PERIOD]
    # Acknowledged ahead (a batch): the loop runs until it is RECORDER_LAG ahead again.
    assert p.on_recorded(START + 10 * PERIOD, 1.3).periods == []  # the command is not in
    flown = [p.on_command(START + k * PERIOD, 1.4).periods
             for k in range(RECORDER_LAG + 1, 2 * RECORDER_LAG + 20)]
    assert sum(map(len, flown)) == 10 and p.tick_ns == START + (RECORDER_LAG + 11) * PERIOD
    # Silent past lockstep_timeout_s: it flies on, as without any answer.
    plan = p.on_timer(1.4 + 1.0)
    assert len(plan.periods) == 1 and p.timeouts == 1
    assert plan.periods[0].waited_for == ("the recorder's acknowledgement of t = 1.220 s on "
                                          "/recorder/recorded",)


def test_lockstep_on_commands_only_flies_the_latest_wind():
    p, t = started_lockstep(lockstep_wind_period_s=0.0)
    p.on_wind(START + 10 * PERIOD, 8.5, t)  # however far ahead: the latest wind
    assert [pd.wind for pd in p.on_command(START, t + 0.01).periods] == [8.5]
    assert p.on_command(START, t + 0.02).periods == []  # answers the old tick: wait
    assert stamps(p.on_command(START + 5 * PERIOD, t + 0.03)) == [START + 2 * PERIOD]


def test_lockstep_repeats_the_clock_while_it_waits():
    p, t = started_lockstep(lockstep_timeout_s=10.0)
    step = 1 / 32  # exact in binary: the 0.1 s repeat falls on every fourth call
    repeats = [k for k in range(1, 33) if p.on_timer(t + k * step).clock]
    assert repeats == [4, 8, 12, 16, 20, 24, 28, 32]
    assert p.published == 0


def test_lockstep_times_out_and_goes_on_with_what_it_has():
    p, t = started_lockstep()
    p.on_wind(START, 7.25, t)  # the wind is in, the command never comes
    assert p.on_timer(t + 0.999).periods == []
    plan = p.on_timer(t + 1.0)
    assert [pd.wind for pd in plan.periods] == [7.25] and p.timeouts == 1
    assert plan.periods[0].waited_for == (
        "a bridle_angle_cmd/stamped stamped at or after the tick",)
    assert plan.log == [("warning", "lockstep: no answer within 1 s at t = 1.000 s; going on "
                                    "with the last command and wind (1 time-outs so far)")]
    plan = p.on_timer(t + 2.0)  # the next tick times out too; the warning is throttled
    assert len(plan.periods) == 1 and p.timeouts == 2 and not plan.log
    plan = p.on_timer(t + 2.0 + WARNING_PERIOD_S)
    assert logged(plan, "(3 time-outs so far)")


def test_lockstep_paced_is_never_ahead_of_the_wall():
    p, t = started_lockstep(real_time_factor=1.0, lockstep_wind_period_s=0.0)
    assert p.on_command(START, t + 0.01).periods == []  # answered, but 20 ms are not up
    assert len(p.on_timer(t + 0.02).periods) == 1


def test_stale_wind_is_said_once_then_held_or_replaced_and_fresh_wind_clears_it():
    p = pacer(stale_wind="fallback", wind_speed=6.0, wind_timeout_s=0.1)
    assert [pd.wind for pd in p.on_timer(0.0).periods] == [6.0]  # wind_speed before any wind
    p.on_wind(0, 7.5, 0.0)
    winds = [p.on_timer(0.0) for _ in range(8)]  # aged 0, 20, ... 140 ms at the periods
    assert [plan.periods[0].wind for plan in winds] == [7.5] * 6 + [6.0] * 2
    assert [plan.periods[0].wind_stale for plan in winds] == [False] * 6 + [True] * 2
    assert winds[6].log == [("warning", "no wind message for 0.1 s: falling back to "
                                        "wind_speed = 6 m/s")]
    assert not winds[7].log
    plan = p.on_wind(0, 8.0, 0.0)
    assert plan.log == [("info", "wind messages are back (8 m/s)")] and not p.wind_stale
    held = pacer(wind_timeout_s=0.1)
    held.on_wind(0, 7.5, 0.0)
    plans = [held.on_timer(0.0) for _ in range(7)]
    assert plans[6].periods[0].wind == 7.5 and plans[6].periods[0].wind_stale
    assert plans[6].log == [("warning", "no wind message for 0.1 s: holding 7.5 m/s")]


def test_lockstep_wind_age_is_the_ticks_time_minus_the_samples_stamp():
    p, t = started_lockstep(lockstep_wind_period_s=0.0, wind_timeout_s=0.5)
    p.on_wind(START - 600 * MS, 7.5, t)  # 0.6 s old at the tick
    plan = p.on_command(START, t)
    assert plan.periods[0].wind_stale and logged(plan, "no wind message for 0.5 s")


def test_a_long_lockstep_wait_is_said_naming_what_is_missing():
    p, t = started_lockstep(lockstep_timeout_s=3600.0)
    assert p.waiting_for == ("a bridle_angle_cmd/stamped stamped at or after the tick",
                             "the tick's wind sample")
    p.on_wind(START, 7.25, t)  # the wind node answers; the controller is dead
    assert p.waiting_for == ("a bridle_angle_cmd/stamped stamped at or after the tick",)
    assert not p.on_timer(t + LOCKSTEP_WAIT_WARNING_S - 0.01).log
    plan = p.on_timer(t + LOCKSTEP_WAIT_WARNING_S)
    assert plan.log == [("warning", "lockstep: waiting 2.0 s so far for a "
                                    "bridle_angle_cmd/stamped stamped at or after the tick at "
                                    "t = 1.000 s (lockstep_timeout_s = 3600 s)")]
    assert not p.on_timer(t + LOCKSTEP_WAIT_WARNING_S + 1.0).log  # throttled
    plan = p.on_timer(t + LOCKSTEP_WAIT_WARNING_S + WARNING_PERIOD_S)
    assert logged(plan, "waiting 7.0 s so far") and plan.periods == [] and p.timeouts == 0
    plan = p.on_command(START, t + 10.0)
    assert stamps(plan) == [START + PERIOD]  # answered: flies on, without a gap
    assert plan.periods[0].waited_for == ()
    assert p.waiting_for == ("a bridle_angle_cmd/stamped stamped at or after the tick",
                             "the tick's wind sample")


def test_commands_that_stop_go_stale_once_then_safe_until_the_next():
    p = pacer(clock_mode="wall", command_timeout_s=0.1, stale_command="safe")
    plan = p.on_timer(0.2)  # no command yet: the initial one is not stale
    assert not any(pd.command_stale for pd in plan.periods) and not plan.safe_command
    assert p.command_received() == Plan()
    plan = p.on_timer(0.4)  # 10 periods, 0.2 s without a command
    # Stale once older than 0.1 s at the start of a period: from the 7th on.
    assert [pd.command_stale for pd in plan.periods] == [False] * 6 + [True] * 4
    assert plan.safe_command and plan.log == [(
        "warning", "no bridle command for 0.1 s: going to the safe command (safe_delta_deg; r: "
                   "the kite's)")]
    plan = p.on_timer(0.6)
    assert all(pd.command_stale for pd in plan.periods) and not plan.safe_command and not plan.log
    assert p.command_received().log == [("info", "bridle commands are back")]
    assert not any(pd.command_stale for pd in p.on_timer(0.7).periods)
    held = pacer(clock_mode="wall", command_timeout_s=0.1)  # the default: hold the last one
    held.command_received()
    plan = held.on_timer(0.2)
    assert not plan.safe_command and logged(plan, "holding the last one")


def test_one_clock_owner_a_named_one_or_an_unnamed_one_once_the_wait_is_over():
    assert clock_owner_refusal([], done=True) is None
    refusal = clock_owner_refusal(["/sim2"], done=False)
    assert refusal is not None and "/sim2" in refusal and "one clock owner" in refusal
    unknown = ["/_NODE_NAME_UNKNOWN_"]
    assert clock_owner_refusal(unknown, done=False) is None  # its name may still come
    assert "a node not yet named" in (clock_owner_refusal(unknown, done=True) or "")


def test_a_sim_timer_fires_at_each_multiple_of_its_period_since_it_was_made():
    timer = SimTimer(0, 50 * MS)
    assert [t for t in range(0, 200 * MS + 1, 10 * MS) if timer.due(t)] == \
        [50 * MS, 100 * MS, 150 * MS, 200 * MS]
    assert not timer.due(200 * MS)  # the same time again: called already


def test_a_sim_timer_skips_the_calls_a_jump_passed_over_and_keeps_its_grid():
    timer = SimTimer(0, 50 * MS)
    assert timer.due(NS)  # the first /clock: 1 s, past 20 periods, fires once
    assert not timer.due(NS + 49 * MS)
    assert timer.due(NS + 50 * MS)
    assert timer.due(NS + 170 * MS)  # 1.15 s passed: once, and the next is due at 1.2 s
    assert not timer.due(NS + 199 * MS) and timer.due(NS + 200 * MS)


def test_a_sim_timer_made_off_the_grid_keeps_its_own_and_restarts_on_a_clock_gone_back():
    timer = SimTimer(7 * MS, 50 * MS)
    assert not timer.due(50 * MS) and timer.due(57 * MS)
    assert not timer.due(10 * MS)  # back before the last call: restarted at 10 ms
    assert not timer.due(59 * MS) and timer.due(60 * MS)
    with pytest.raises(ValueError):
        SimTimer(0, 0)
