"""The simulator node's tables: its parameters and topics (``kite-simulator --help``).

- :data:`PARAMETERS`: read by :func:`kite_ros.simulator_config.build_config` (SI units, degrees
  only in ``…_deg`` names); the clock and lockstep rows from :data:`PACING`, the motor, sensor,
  reel and winch rows from their dataclasses.
- :data:`TOPICS`: names relative to the node's namespace, SI units, radians, frame ``world``.
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from kite_ros.actuator import MotorParams, ReelParams
from kite_ros.lockstep import LOCKSTEP_MATCH_WAIT_S, RECORDER_LAG
from kite_ros.model.checks import WIND_RANGE
from kite_ros.nodes.common import Param, Topic, field_parameters
from kite_ros.sensors import SensorParams
from kite_ros.winch import WinchParams

PACING: tuple[tuple[str, Any, str, str, tuple[float, float] | None, bool], ...] = (
    # name, default, description, unit, range, read-only
    ("physics_dt", 0.01, "RK4 step", "s", (1.0e-4, 0.1), True),
    ("publish_rate_hz", 50.0, "state publication rate (an integer number of physics steps)",
     "Hz", (0.1, 1000.0), True),
    ("marker_rate_hz", 10.0, "markers publication rate (sim time)", "Hz", (0.1, 1000.0), True),
    ("telemetry_rate_hz", 0.0,
     "rate of altitude, bridle_angle, bridle_length, angle_of_attack, line_tension, "
     "line_length, winch_power and flight_state (sim time; also on a lockstep time-out); "
     "pose, line_angle, joint_states and /clock stay at publish_rate_hz; 0: publish_rate_hz",
     "Hz", (0.0, 1000.0), False),
    ("clock_mode", "wall", "wall: real time | sim: publish /clock, run at real_time_factor", "",
     None, True),
    ("real_time_factor", 0.0, "sim mode: sim seconds per wall second; 0: as fast as possible",
     "", (0.0, 10000.0), True),
    ("sim_start_time_s", 1.0, "sim mode: sim time of the initial state", "s", (0.0, 1.0e9),
     True),
    ("end_time_s", 0.0,
     "sim time after the initial state at which the simulation holds (the last tick at or "
     "before it); 0: no end; raising it flies on", "s", (0.0, 1.0e9), False),
    ("lockstep", False, "sim mode: wait for answers before each period", "", None, True),
    ("lockstep_command", True,
     "lockstep: wait for a bridle_angle_cmd/stamped at/after the state's time", "", None, True),
    ("lockstep_wind_period_s", 0.0,
     "lockstep: also wait for a wind sample stamped after t - this; 0: do not wait for wind",
     "s", (0.0, 60.0), True),
    ("lockstep_hold", False,
     "lockstep: hold the first tick until this is set false (an orchestrator's start gate: "
     "it starts the node held and releases it once its nodes are subscribed); the hold and "
     "the release are logged; once the run has started it holds nothing (said)", "", None,
     False),
    ("lockstep_subscriptions", Parameter.Type.STRING_ARRAY,
     "lockstep: TOPIC=COUNT entries, the subscriptions on each topic (absolute name) that the "
     "node's writers must have matched before the first tick, besides those its own graph "
     "shows (an orchestrator's count, set with the release of lockstep_hold: its graph may "
     f"show a subscription before the node's does); waited for up to {LOCKSTEP_MATCH_WAIT_S:g} s",
     "", None, False),
    ("lockstep_recorder", "",
     "lockstep: a recorder's acknowledgements to wait for (its ~/recorded: /recorder/recorded "
     f"for kite-recorder), so that it lags at most {RECORDER_LAG} ticks behind and loses "
     "nothing to the writers' histories; empty: do not wait", "", None, True),
    ("lockstep_start_delay_s", 0.5,
     "lockstep: wall time between seeing the answering nodes (and the release of "
     "lockstep_hold) and the first tick, for them to discover each other", "s", (0.0, 60.0),
     False),
    ("lockstep_timeout_s", 1.0, "lockstep: longest wait for an answer (wall time)", "s",
     (0.001, 3600.0), False),
)
"""The pacer's rows (:class:`kite_ros.lockstep.PacerConfig`), the fleet's too."""

PARAMETERS: dict[str, Param] = {
    "kite_params_file": Param(
        "", "YAML of kite parameters (kite_ros.model.load_params); empty: the paper's Table 1",
        read_only=True),
    "initial_delta_deg": Param(
        55.0, "initial bridle angle (and motor command)", "deg", (1.0, 179.0), read_only=True),
    "initial_state": Param(
        Parameter.Type.DOUBLE_ARRAY,
        "initial [Γ, Γ̇, θ, θ̇]; unset: the useful equilibrium of initial_delta_deg and wind_speed",
        "rad, rad/s", read_only=True),
    "wind_speed": Param(
        7.0, "wind before the first wind message, and the stale_wind fallback", "m/s", WIND_RANGE),
    "wind_timeout_s": Param(
        1.0, "a wind message older than this is stale; 0: never", "s", (0.0, 3600.0)),
    "stale_wind": Param("hold", "stale wind: hold the last one | fallback to wind_speed"),
    "command_timeout_s": Param(
        1.0, "after a first bridle command, none for this long (sim time) is stale; 0: never",
        "s", (0.0, 3600.0)),
    "stale_command": Param(
        "hold", "stale commands: hold the last one | safe: command safe_delta_deg (and the "
        "kite's r)"),
    "safe_delta_deg": Param(55.0, "stale_command safe: the bridle angle commanded", "deg",
                            (1.0, 179.0)),
    **{name: Param(default, description, unit, bounds, read_only=fixed)
       for name, default, description, unit, bounds, fixed in PACING},
    **field_parameters(MotorParams),
    **field_parameters(SensorParams, read_only=True),
    "reel_enabled": Param(
        False, "move the bridle length r with the reel (bridle_length_cmd); false: r stays at "
        "the kite's r", read_only=True),
    **field_parameters(ReelParams, read_only=True),
    "winch_enabled": Param(
        False, "move the main line's length l with the ground winch (line_length_cmd); false: "
        "l stays at the kite's l", read_only=True),
    **field_parameters(WinchParams, read_only=True),
}

TOPICS: dict[str, Topic] = {
    "pose": Topic("publishes", PoseStamped, "the kite frame at the centre of mass, frame world",
                  "m, quaternion"),
    "line_angle": Topic("publishes", Float64, "Γ, the elevation of the line", "rad"),
    "joint_states": Topic("publishes", JointState,
                          "joints line_angle, pitch, bridle_angle (applied δ), bridle_length "
                          "(applied r), line_length (applied l)", "rad, rad/s; m, m/s"),
    "altitude": Topic("publishes", Float64,
                      "height of the centre of mass (this and the rest: at telemetry_rate_hz)",
                      "m"),
    "bridle_angle": Topic("publishes", Float64, "δ applied by the motor", "rad"),
    "bridle_length": Topic("publishes", Float64, "r applied by the reel (the kite's r when off)",
                           "m"),
    "angle_of_attack": Topic("publishes", Float64, "α", "rad"),
    "line_tension": Topic("publishes", Float64, "tension of the main line", "N"),
    "line_length": Topic("publishes", Float64,
                         "main line length l the winch applies (the kite's l when off)", "m"),
    "winch_power": Topic("publishes", Float64,
                         "reel-out power T·l̇ (positive: the kite drives the winch; 0 when off)",
                         "W"),
    "flight_state": Topic(
        "publishes", String,
        "one JSON object: t, stalled, past_zenith, on_ground, line_slack, frozen, wind, "
        "wind_stale, command_stale, waiting_for (lockstep: the answers a state was flown "
        "without, after lockstep_timeout_s)"),
    "markers": Topic("publishes", MarkerArray,
                     "the plate and the line at its current length, at marker_rate_hz", "m"),
    "/tf": Topic("publishes", "tf2_msgs/msg/TFMessage", "world → kite", "m, quaternion",
                 when="tf2_msgs installed"),
    "/clock": Topic("publishes", Clock, "sim time, once a period", qos="clock",
                    when="clock_mode: sim"),
    "bridle_angle_cmd": Topic("subscribes", Float64, "the motor's command δ, held", "rad"),
    "bridle_length_cmd": Topic(
        "subscribes", Float64, "the reel's command r, held (refused while reel_enabled is false)",
        "m"),
    "line_length_cmd": Topic(
        "subscribes", Float64,
        "the winch's command l, held (refused while winch_enabled is false, or outside "
        "[l_min, l_max])", "m"),
    "bridle_angle_cmd/stamped": Topic(
        "subscribes", JointState,
        "the same, joint bridle_angle (and bridle_length, m, with the reel; line_length, m, "
        "with the winch); its stamp answers a lockstep tick", "rad, m"),
    "wind": Topic("subscribes", Vector3Stamped,
                  "the wind, x = W0, held (lockstep: samples kept for their ticks)", "m/s"),
    "~/reset": Topic("serves", Trigger, "fly again from the initial state"),
}
