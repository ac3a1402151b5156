"""Generate ``config/foxglove/kite.json``, the Foxglove layout of a kite_ros run (live or bag).

Run ``.venv/bin/python config/foxglove/make_layout.py`` after a change; ``test_foxglove.py``
checks that the committed file is what this writes and that every message path in it names a
topic and a field of a recorded run. Built with ``foxglove.layouts`` (foxglove-sdk).

- 3D: the ``markers`` (plate, line) and the wind arrow of the ``kite`` script, following the
  ``kite`` frame (from ``/tf`` in a bag, ``/foxglove/transforms`` live).
- Plots: Q's altitude (l·sin Γ, from ``joint_states``) against ``altitude_setpoint``; Γ and θ;
  δ commanded (dashed) against applied, with the motor's limits; r applied; wind, true and
  measured; line tension.
- State transitions: stalled, frozen, slack line (from the JSON of ``flight_state``), saturated.
- Raw messages (``flight_state``) and the nodes' parameters.

A Foxglove user script turns ``joint_states`` and ``flight_state`` into ``/studio_script/kite``
(fields in :data:`SCRIPT_FIELDS`): message paths cannot compute l·sin Γ or read JSON. The line
length and δ limits are those of ``config/controller.yaml``'s kite and motor defaults
(:data:`LINE_LENGTH_M`, :data:`DELTA_LIMITS_RAD`); edit them here for another kite.
"""

from __future__ import annotations

import math
from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).with_name("kite.json")
LINE_LENGTH_M = 100.0
DELTA_LIMITS_RAD = (math.radians(20.0), math.radians(80.0))
SCRIPT_OUTPUT = "/studio_script/kite"
WIND_ARROW = "/studio_script/wind_arrow"
SCRIPT_FIELDS = ("q_altitude", "delta_min", "delta_max", "stalled", "frozen", "line_slack",
                 "past_zenith", "on_ground")

KITE_SCRIPT = f"""\
// kite_ros: Q's altitude and the flight-state flags of a run, for the plots and the state panel.
// Message paths cannot compute l·sin(Γ) or read the JSON of /flight_state, so this script does.
import {{ Input }} from "./types.ts";

export const inputs = ["/joint_states", "/flight_state"];
export const output = "{SCRIPT_OUTPUT}";

const L = {LINE_LENGTH_M!r}; // m, line length (the Table 1 kite)
const DELTA_MIN = {DELTA_LIMITS_RAD[0]!r}; // rad, the motor's lower stop (20°)
const DELTA_MAX = {DELTA_LIMITS_RAD[1]!r}; // rad, the motor's upper stop (80°)

type Out = {{
  q_altitude: number; delta_min: number; delta_max: number; stalled: boolean;
  frozen: boolean; line_slack: boolean; past_zenith: boolean; on_ground: boolean;
}};
const last: Out = {{
  q_altitude: NaN, delta_min: DELTA_MIN, delta_max: DELTA_MAX, stalled: false,
  frozen: false, line_slack: false, past_zenith: false, on_ground: false,
}};

export default function script(
  event: Input<"/joint_states"> | Input<"/flight_state">,
): Out {{
  if (event.topic === "/joint_states") {{
    last.q_altitude = L * Math.sin(event.message.position[0]);
  }} else {{
    const state = JSON.parse(event.message.data);
    last.stalled = state.stalled; last.frozen = state.frozen; last.line_slack = state.line_slack;
    last.past_zenith = state.past_zenith; last.on_ground = state.on_ground;
  }}
  return {{ ...last }};
}}
"""

WIND_SCRIPT = f"""\
// kite_ros: an arrow along the wind (x of world, 1 m per m/s) 5 m upwind of the kite.
import {{ Input }} from "./types.ts";
import {{ SceneUpdate }} from "@foxglove/schemas";

export const inputs = ["/pose", "/wind"];
export const output = "{WIND_ARROW}";

let wind = 0;

export default function script(event: Input<"/pose"> | Input<"/wind">): SceneUpdate | undefined {{
  if (event.topic === "/wind") {{
    wind = event.message.vector.x;
    return undefined;
  }}
  const p = event.message.pose.position;
  return {{
    deletions: [],
    entities: [{{
      timestamp: event.message.header.stamp, frame_id: "world", id: "wind",
      lifetime: {{ sec: 0, nsec: 0 }}, frame_locked: false, metadata: [],
      arrows: [{{
        pose: {{ position: {{ x: p.x - 5 - wind, y: p.y, z: p.z }},
                orientation: {{ x: 0, y: 0, z: 0, w: 1 }} }},
        shaft_length: wind, shaft_diameter: 0.15, head_length: 0.6, head_diameter: 0.4,
        color: {{ r: 0.2, g: 0.6, b: 1.0, a: 1.0 }},
      }}],
      cubes: [], spheres: [], cylinders: [], lines: [], triangles: [], texts: [], models: [],
    }}],
  }};
}}
"""


def series(value: str, label: str, **style: object) -> fl.PlotSeries:
    """A plot series on the receive time (log time in a bag, as the recorder wrote it)."""
    return fl.PlotSeries(value=value, label=label, enabled=True, **style)  # type: ignore[arg-type]


def plot(title: str, *paths: fl.PlotSeries, y_label: str) -> fl.PlotPanel:
    """A plot panel, synced with the others."""
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=list(paths), show_legend=True, is_synced=True, y_axis_label=y_label))


def state(value: str, label: str) -> fl.StateTransitionsSeries:
    """A state-transitions row."""
    return fl.StateTransitionsSeries(value=value, label=label, enabled=True)


def layout() -> fl.Layout:
    """The kite layout."""
    three_d = fl.ThreeDeePanel(title="Kite", config=fl.ThreeDeeConfig(
        follow_tf="kite", fixed_frame="world", follow_mode="follow-position",
        topics={"/markers": fl.BaseRendererRosMarkerTopicSettings(visible=True),
                WIND_ARROW: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    plots = [
        plot("Q altitude against setpoint",
             series(f"{SCRIPT_OUTPUT}.q_altitude", "Q altitude l·sinΓ"),
             series("/altitude_setpoint.data", "setpoint", line_style="dashed"),
             y_label="m"),
        plot("Γ and θ", series("/joint_states.position[0]", "Γ line angle"),
             series("/joint_states.position[1]", "θ pitch"), y_label="rad"),
        plot("δ commanded and applied",
             series("/bridle_angle_cmd.data", "δ commanded", line_style="dashed"),
             series("/bridle_angle.data", "δ applied"),
             series(f"{SCRIPT_OUTPUT}.delta_min", "δ min", line_style="dotted"),
             series(f"{SCRIPT_OUTPUT}.delta_max", "δ max", line_style="dotted"),
             y_label="rad"),
        plot("Bridle length r", series("/bridle_length.data", "r applied"), y_label="m"),
        plot("Wind", series("/wind/true.vector.x", "true"),
             series("/wind.vector.x", "measured", line_style="dashed"), y_label="m/s"),
        plot("Line tension", series("/line_tension.data", "tension"), y_label="N"),
    ]
    states = fl.StateTransitionsPanel(title="Flight state", config=fl.StateTransitionsConfig(
        paths=[state(f"{SCRIPT_OUTPUT}.stalled", "stalled"),
               state("/saturated.data", "saturated"),
               state(f"{SCRIPT_OUTPUT}.frozen", "frozen"),
               state(f"{SCRIPT_OUTPUT}.line_slack", "slack line")],
        is_synced=True, show_legend=True))
    side = fl.TabContainer(tabs=[
        fl.TabItem(title="flight_state", content=fl.RawMessagesPanel(
            config=fl.RawMessagesConfig(topic_path="/flight_state"))),
        fl.TabItem(title="parameters", content=fl.ParametersPanel()),
    ])
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=three_d),
        fl.SplitItem(proportion=1, content=states),
        fl.SplitItem(proportion=2, content=side),
    ])
    right = fl.SplitContainer(direction="column",
                              items=[fl.SplitItem(content=p) for p in plots])
    return fl.Layout(
        content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1, content=left), fl.SplitItem(proportion=1, content=right)]),
        user_scripts={"kite": fl.UserScript(name="kite", source_code=KITE_SCRIPT),
                      "wind_arrow": fl.UserScript(name="wind arrow", source_code=WIND_SCRIPT)})


def text() -> str:
    """The layout file's text: indented JSON and a final newline."""
    import json

    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    OUT.write_text(text(), encoding="utf-8")
    print(f"wrote {OUT}")
