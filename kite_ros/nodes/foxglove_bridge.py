"""The Foxglove bridge node: the ROS graph (or a recorded bag) as a Foxglove WebSocket server.

Built on ``foxglove-sdk``'s WebSocket server; the Foxglove app connects to
``ws://127.0.0.1:8765`` ("Open connection" → Foxglove WebSocket).

- **Topics.** Every topic of the graph (except ``exclude``) is advertised as it is discovered,
  as a channel of raw CDR with its ``ros2msg`` schema: the bytes from the wire (a raw
  subscription, QoS chosen as the recorder chooses it) and the schema text the recorder writes
  (:func:`kite_ros.recording.message_definition`), so a live run and its bag look the same.
- **Time.** With ``use_sim_time`` the server has the ``time`` capability: the node's sim time
  (its ROS clock, fed by ``/clock``) is the server time, broadcast as it changes, and messages
  carry it as their log times (ns).
- **Frames.** Each ``pose`` (geometry_msgs/PoseStamped, frame ``world``) is also sent on
  ``/foxglove/transforms`` as Foxglove ``FrameTransforms``: ``world → kite`` (the pose) and
  ``world → line_anchor`` (identity: the anchor is the origin of ``world``), so the 3D panel
  places the kite without tf2_msgs.
- **Client publish.** A client may advertise ``altitude_setpoint`` (m, height of Q) and
  ``bridle_angle_cmd`` (rad), std_msgs/msg/Float64 in ``cdr`` or ``json`` (``{"data": x}``).
  Each value is checked as the controller and the simulator check it: finite, the setpoint
  within (0, l) of the kite of ``kite_params_file``, δ within ``delta_min_deg``..
  ``delta_max_deg``. A refused value, an unknown channel or topic, or bytes that do not decode
  are logged (throttled) and never published.
- **Parameters.** Named ``<node>.<parameter>`` (``/simulator.wind_speed``), read and set through
  the nodes' own ``get_parameters`` / ``set_parameters`` services, so each node validates its
  own values; a refusal is sent to the client as a warning status with the node's reason.
  Changes on ``/parameter_events`` (anyone's) go to the clients subscribed to parameters.
- **Services.** Services found in the graph (``std_srvs/srv/Trigger`` ``/simulator/reset`` and
  any other whose type is installed, except the parameter and type-description services) are
  advertised with their ``ros2msg`` request and response schemas and called with the CDR the
  client sends.
- **Playing a bag.** With ``bag`` set the server serves that recorded run instead of the graph,
  with the ``PlaybackControl`` capability: play, pause, seek and speed from the app's playback
  bar; the bag's log times are the server time, ``/clock`` included.

Parameters (read only): ``host`` (``127.0.0.1``; loopback unless a user asks), ``port`` (8765;
0 picks a free one, logged), ``exclude``, ``discovery_period_s``, ``queue_depth``, ``bag``,
``kite_params_file``, ``delta_min_deg``, ``delta_max_deg``.
"""

from __future__ import annotations

import bisect
import functools
import json
import math
import re
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import foxglove
from foxglove.channels import FrameTransformsChannel
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3
from foxglove.websocket import (
    Capability,
    ChannelView,
    Client,
    ClientChannel,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
    ServiceRequest,
)
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.msg import ParameterType as RosParameterType
from rcl_interfaces.msg import ParameterValue as RosParameterValue
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.clock import Clock, ClockType
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.subscription import MessageInfo
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from kite_ros.bag_ros import message_class, profile_from_qos, subscription_qos
from kite_ros.model import KiteParams, load_params
from kite_ros.nodes.common import (
    InputCheck,
    KiteNode,
    Param,
    ParameterError,
    Topic,
    bind_parameters,
    create_publisher,
    declare_parameters,
    run_node,
)
from kite_ros.nodes.recorder import DEFAULT_EXCLUDE
from kite_ros.recording import BagError, BagReader, message_definition
from kite_ros.recording.msgdefs import DELIMITER, share_prefixes

TRANSFORMS_TOPIC = "/foxglove/transforms"
#: Service types the bridge does not advertise: every node has them, the Parameters capability
#: covers the parameter ones.
HIDDEN_SERVICE_PACKAGES = ("rcl_interfaces/", "type_description_interfaces/")
ENCODINGS = ["cdr", "json"]
CALL_TIMEOUT_S = 2.0

PARAMETERS: dict[str, Param] = {
    "host": Param("127.0.0.1", "address the WebSocket server binds (loopback by default)",
                  read_only=True),
    "port": Param(8765, "WebSocket port; 0: any free port", "", (0, 65535), read_only=True),
    "exclude": Param(DEFAULT_EXCLUDE, "topics not forwarded", read_only=True),
    "discovery_period_s": Param(0.5, "graph scan period for new topics and services", "s",
                                (0.05, 60.0), read_only=True),
    "queue_depth": Param(100, "subscription history depth", "messages", (1, 100000),
                         read_only=True),
    "bag": Param("", "a bag directory to serve with playback control instead of the graph",
                 read_only=True),
    "kite_params_file": Param(
        "", "YAML of kite parameters (its line length bounds the setpoint); empty: Table 1",
        read_only=True),
    "delta_min_deg": Param(20.0, "lowest bridle angle a client may command", "deg",
                           (1.0, 179.0), read_only=True),
    "delta_max_deg": Param(80.0, "highest bridle angle a client may command", "deg",
                           (1.0, 179.0), read_only=True),
}


TOPICS: dict[str, Topic] = {
    "(every topic)": Topic("subscribes", None,
                           "each topic found but 'exclude', raw, forwarded as CDR", qos="adapted"),
    "/clock": Topic("subscribes", ClockMsg, "the server time", qos="clock",
                    when="use_sim_time"),
    "pose": Topic("subscribes", PoseStamped, "world → kite for /foxglove/transforms",
                  "m, quaternion"),
    "/parameter_events": Topic("subscribes", ParameterEvent,
                               "parameter changes, to the clients subscribed to them"),
    "altitude_setpoint": Topic("publishes", Float64, "a client's setpoint of Q, checked", "m",
                               qos="latched", when="a client publishes it"),
    "bridle_angle_cmd": Topic("publishes", Float64, "a client's δ command, checked", "rad",
                              when="a client publishes it"),
}


@dataclass(frozen=True)
class BridgeConfig:
    """What the bridge runs on, from its parameters."""

    host: str
    port: int
    exclude: frozenset[str]
    discovery_period_s: float
    queue_depth: int
    bag: Path | None
    kite: KiteParams
    delta_range: tuple[float, float]


def build_config(values: Mapping[str, Any]) -> BridgeConfig:
    """Check the parameters; :class:`ValueError` naming the bad one."""
    lo, hi = math.radians(values["delta_min_deg"]), math.radians(values["delta_max_deg"])
    if not lo < hi:
        raise ValueError(f"delta_min_deg ({values['delta_min_deg']:g}) must be below "
                         f"delta_max_deg ({values['delta_max_deg']:g})")
    bag = Path(values["bag"]) if values["bag"] else None
    if bag is not None and not bag.exists():
        raise ValueError(f"bag: {bag} does not exist")
    path = values["kite_params_file"]
    return BridgeConfig(
        host=str(values["host"]), port=int(values["port"]),
        exclude=frozenset(values["exclude"] or ()),
        discovery_period_s=float(values["discovery_period_s"]),
        queue_depth=int(values["queue_depth"]), bag=bag,
        kite=load_params(path) if path else KiteParams(), delta_range=(lo, hi))


# --- schemas -----------------------------------------------------------------------------------

def ros2msg_schema(type_name: str) -> foxglove.Schema:
    """The channel schema of ``type_name``: the recorder's complete definition."""
    definition = message_definition(type_name)
    return foxglove.Schema(name=type_name, encoding=definition.encoding,
                           data=definition.text.encode())


_SRV_SEPARATOR = re.compile(r"^---[ \t]*$", re.MULTILINE)
_FIELD_TYPE = re.compile(r"^\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+\w+", re.MULTILINE)


def service_schema(type_name: str) -> foxglove.ServiceSchema:
    """Request and response schemas of ``pkg/srv/Type`` from its ``.srv`` file.

    Each part gets the dependencies of its fields appended as in a ``ros2msg`` message
    definition; :class:`BagError` if the file is not installed.
    """
    package, _, name = type_name.split("/")
    for prefix in share_prefixes():
        path = prefix / "share" / package / "srv" / f"{name}.srv"
        if path.is_file():
            break
    else:
        raise BagError(f"no .srv file for {type_name}")
    parts = _SRV_SEPARATOR.split(path.read_text(encoding="utf-8"), maxsplit=1)
    if len(parts) != 2:
        raise BagError(f"{path}: no '---' between request and response")
    request, response = parts[0], parts[1].lstrip("\n")

    def schema(part: str, suffix: str) -> foxglove.MessageSchema:
        text = part
        for field in sorted(set(_FIELD_TYPE.findall(part))):
            if "/" in field or field[:1].isupper():
                dep = field if "/" in field else f"{package}/{field}"
                pkg, _, dep_name = dep.rpartition("/")
                text += f"\n{DELIMITER}MSG: {dep}\n" + \
                    message_definition(f"{pkg}/msg/{dep_name}").text
        return foxglove.MessageSchema(encoding="cdr", schema=foxglove.Schema(
            name=f"{type_name}_{suffix}", encoding="ros2msg", data=text.encode()))

    return foxglove.ServiceSchema(name=type_name, request=schema(request, "Request"),
                                  response=schema(response, "Response"))


def frame_transforms(pose: PoseStamped) -> FrameTransforms:
    """``world → kite`` from a pose, and ``world → line_anchor`` (the origin)."""
    stamp = Timestamp(sec=pose.header.stamp.sec, nsec=pose.header.stamp.nanosec)
    p, q = pose.pose.position, pose.pose.orientation
    parent = pose.header.frame_id or "world"
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id="kite",
                       translation=Vector3(x=p.x, y=p.y, z=p.z),
                       rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)),
        FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id="line_anchor",
                       translation=Vector3(), rotation=Quaternion(w=1.0)),
    ])


# --- parameters: ROS <-> Foxglove ---------------------------------------------------------------

def to_foxglove_parameter(name: str, value: RosParameterValue) -> foxglove.Parameter | None:
    """A ROS parameter value as a Foxglove parameter (doubles keep their float type)."""
    python: Any = parameter_value_to_python(value)
    if value.type == RosParameterType.PARAMETER_NOT_SET:
        return None
    if value.type == RosParameterType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=float(python), type=foxglove.ParameterType.Float64)
    if value.type == RosParameterType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(name, value=[float(v) for v in python],
                                  type=foxglove.ParameterType.Float64Array)
    if value.type == RosParameterType.PARAMETER_BYTE_ARRAY:
        return foxglove.Parameter(name, value=bytes(python))
    # Integer, bool and string arrays come as array.array or list: a list either way.
    return foxglove.Parameter(name, value=python if isinstance(python, (str, bool, int, float))
                              else list(python))


def to_ros_value(value: Any, current: RosParameterValue | None) -> RosParameterValue:
    """A client's value as the ROS type of the parameter's current value where it allows.

    The app sends ``3`` for a double set to 3.0; ROS would refuse the int as a type change.
    """
    if current is not None and isinstance(value, int) and not isinstance(value, bool):
        if current.type == RosParameterType.PARAMETER_DOUBLE:
            value = float(value)
    if current is not None and isinstance(value, list) and \
            current.type == RosParameterType.PARAMETER_DOUBLE_ARRAY:
        value = [float(v) for v in value]
    return Parameter("_", value=value).get_parameter_value()


def split_parameter_name(full: str) -> tuple[str, str] | None:
    """``/ns/node.param.sub`` → (``/ns/node``, ``param.sub``); None if it is not of that form."""
    node, dot, name = full.partition(".")
    if not dot or not node.startswith("/") or not name:
        return None
    return node, name


# --- playback of a bag --------------------------------------------------------------------------

class Playback:
    """The position, speed and play/pause state of a bag being served; no I/O, no threads.

    Times are the bag's log times (ns). :meth:`due` gives the messages whose time has come
    since the last call, on the steady clock ``now_s`` scaled by the speed.
    """

    def __init__(self, times_ns: list[int]) -> None:
        self.times_ns = times_ns
        self.start_ns = times_ns[0] if times_ns else 0
        self.end_ns = times_ns[-1] if times_ns else 0
        self.current_ns = self.start_ns
        self.index = 0
        self.speed = 1.0
        self.playing = False
        self._anchor: tuple[float, int] | None = None  # (steady s, bag ns) at the last change

    def status(self) -> PlaybackStatus:
        """Playing, paused, or ended (nothing left to play)."""
        if self.index >= len(self.times_ns):
            return PlaybackStatus.Ended
        return PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused

    def command(self, play: bool, speed: float, seek_ns: int | None, now_s: float) -> bool:
        """Apply a client request; True if it seeked."""
        self._advance_clock(now_s)
        if math.isfinite(speed) and speed > 0:
            self.speed = float(speed)
        seeked = seek_ns is not None
        if seek_ns is not None:
            self.current_ns = min(max(int(seek_ns), self.start_ns), self.end_ns)
            self.index = bisect.bisect_left(self.times_ns, self.current_ns)
        self.playing = play and self.index < len(self.times_ns)
        self._anchor = (now_s, self.current_ns) if self.playing else None
        return seeked

    def _advance_clock(self, now_s: float) -> None:
        if self.playing and self._anchor is not None:
            since_s, since_ns = self._anchor
            self.current_ns = min(self.end_ns,
                                  since_ns + int((now_s - since_s) * self.speed * 1e9))

    def due(self, now_s: float) -> range:
        """Indices of the messages to send now; advances the position past them."""
        if not self.playing:
            return range(self.index, self.index)
        self._advance_clock(now_s)
        stop = bisect.bisect_right(self.times_ns, self.current_ns, lo=self.index)
        due = range(self.index, stop)
        self.index = stop
        if self.index >= len(self.times_ns):
            self.playing = False
            self._anchor = None
        return due


# --- the node -----------------------------------------------------------------------------------

class FoxgloveBridgeNode(KiteNode):
    """Serves the graph (or a bag) to Foxglove until shut down."""

    NODE_NAME = "foxglove"

    def __init__(self) -> None:
        self.server: Any = None  # destroy_node may run on a half-built node
        self._playback_thread: threading.Thread | None = None
        super().__init__(self.NODE_NAME)
        declare_parameters(self, PARAMETERS)
        self.config = bind_parameters(self, build_config, lambda _config: None)
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._channels: dict[str, Any] = {}
        self._forwarded: dict[str, Any] = {}
        self._served_services: dict[str, Any] = {}
        self._client_channels: dict[tuple[int, int], ClientChannel] = {}
        self._command_publishers: dict[str, Any] = {}
        self._param_clients: dict[tuple[str, type], Any] = {}
        lo, hi = self.config.delta_range
        l = self.config.kite.l
        # Resolved topic → (its check, its row in TOPICS).
        self._commands: dict[str, tuple[InputCheck, str]] = {
            self.resolve_topic_name("altitude_setpoint"): (InputCheck(
                self, "altitude_setpoint (client)",
                {"data": (math.nextafter(0.0, 1.0), math.nextafter(l, 0.0))}),
                "altitude_setpoint"),
            self.resolve_topic_name("bridle_angle_cmd"): (InputCheck(
                self, "bridle_angle_cmd (client)", {"data": (lo, hi)}), "bridle_angle_cmd"),
        }
        self.transforms = FrameTransformsChannel(TRANSFORMS_TOPIC)
        self._pose_topic = self.resolve_topic_name("pose")
        self._clock_topic = "/clock"
        self._server_time_ns = -1  # the last server time broadcast (sim time, ns)
        if self.config.bag is not None:
            self._start_bag(self.config.bag)
        else:
            self._start_live()

    def _serve(self, **options: Any) -> Any:
        """Start the WebSocket server; a refused address is a parameter error (exit 2)."""
        try:
            return foxglove.start_server(host=self.config.host, port=self.config.port,
                                         server_listener=cast(ServerListener, self),
                                         **options)
        except (RuntimeError, OSError, ValueError) as error:
            raise ParameterError(f"host/port: cannot serve on {self.config.host}:"
                                 f"{self.config.port}: {error}") from None

    # --- live --------------------------------------------------------------------------------

    def _start_live(self) -> None:
        capabilities = [Capability.ClientPublish, Capability.Parameters, Capability.Services]
        if self.sim_time:
            capabilities.append(Capability.Time)
        self.server = self._serve(name="kite_ros", capabilities=capabilities,
                                  supported_encodings=ENCODINGS)
        self.get_logger().info(f"Foxglove WebSocket server on ws://{self.config.host}:"
                               f"{self.server.port} (live graph"
                               f"{', sim time' if self.sim_time else ''})")
        # Parameter changes reach subscribed clients (the Parameters panel) as they happen.
        self.create_subscription(ParameterEvent, "/parameter_events", self._on_parameter_event,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self._scan_graph()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.config.discovery_period_s, self._scan_graph, clock=steady)

    def _scan_graph(self) -> None:
        for topic, _types in self.get_topic_names_and_types():
            if topic in self._forwarded or topic in self.config.exclude:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if publishers:
                self._forward(topic, publishers)
        for service, types in self.get_service_names_and_types():
            if service not in self._served_services and len(types) == 1:
                self._advertise_service(service, types[0])

    def _forward(self, topic: str, publishers: list[TopicEndpointInfo]) -> None:
        types = {p.topic_type for p in publishers}
        self._forwarded[topic] = None
        if len(types) != 1:
            self.get_logger().warning(f"not forwarding {topic}: publishers disagree on its "
                                      f"type ({', '.join(sorted(types))})")
            return
        type_name = types.pop()
        try:
            msg_type = message_class(type_name)
            self._channels[topic] = foxglove.Channel(topic, schema=ros2msg_schema(type_name),
                                                     message_encoding="cdr")
        except BagError as error:
            self.get_logger().warning(f"not forwarding {topic}: {error}")
            return
        qos = subscription_qos([profile_from_qos(p.qos_profile) for p in publishers],
                               self.config.queue_depth)
        self._forwarded[topic] = self.create_subscription(
            msg_type, topic, functools.partial(self._on_message, topic), qos, raw=True)
        self.get_logger().info(f"forwarding {topic} [{type_name}]")

    def _log_time(self, info: MessageInfo) -> int:
        if self.sim_time:
            return self._broadcast_server_time()
        return int(info["received_timestamp"] or time.time_ns())

    def _broadcast_server_time(self) -> int:
        """Send the node's sim time (ns) as the server time when it has changed; return it.

        The server time is the node's ROS clock, the clock the log times are read from.
        Two subscriptions see ``/clock``: rclpy's time source (keep-last 1, so always the
        newest sample) and the forwarding one (``queue_depth`` deep, so it may be working
        through a backlog when lockstep runs fast). Broadcasting the forwarded samples
        would leave the server time behind the data it has sent.
        """
        now_ns = self.now_ns()
        if now_ns != self._server_time_ns:
            self._server_time_ns = now_ns
            self.server.broadcast_time(now_ns)
        return now_ns

    def _on_message(self, topic: str, data: bytes, info: MessageInfo) -> None:
        if topic == self._clock_topic and self.sim_time and self.server is not None:
            clock = deserialize_message(data, ClockMsg).clock
            self._channels[topic].log(data, log_time=clock.sec * 1_000_000_000 + clock.nanosec)
            self._broadcast_server_time()
            return
        log_ns = self._log_time(info)
        self._channels[topic].log(data, log_time=log_ns)
        if topic == self._pose_topic:
            self.transforms.log(frame_transforms(deserialize_message(data, PoseStamped)),
                                log_time=log_ns)

    # --- services ----------------------------------------------------------------------------

    def _advertise_service(self, name: str, type_name: str) -> None:
        self._served_services[name] = None
        if type_name.startswith(HIDDEN_SERVICE_PACKAGES):
            return
        try:
            srv_type = message_class(type_name)
            schema = service_schema(type_name)
        except BagError as error:
            self.get_logger().warning(f"not advertising service {name}: {error}")
            return
        client: Any = self.create_client(srv_type, name)
        self._served_services[name] = client
        handler = functools.partial(self._call_service, client, srv_type)
        self.server.add_services([foxglove.Service(name, schema=schema, handler=handler)])
        self.get_logger().info(f"advertising service {name} [{type_name}]")

    def _call(self, client: Any, request: Any) -> Any:
        """Call a ROS service from a server thread; the node's executor completes the future."""
        if not client.wait_for_service(timeout_sec=CALL_TIMEOUT_S):
            raise RuntimeError(f"service {client.srv_name} is not available")
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _future: done.set())
        if not done.wait(CALL_TIMEOUT_S):
            client.remove_pending_request(future)
            raise RuntimeError(f"service {client.srv_name} did not answer in "
                               f"{CALL_TIMEOUT_S:g} s")
        return future.result()

    def _call_service(self, client: Any, srv_type: Any, request: ServiceRequest) -> bytes:
        if request.encoding != "cdr":
            raise ValueError(f"service {request.service_name}: encoding {request.encoding!r} "
                             "is not supported (cdr only)")
        try:
            ros_request = deserialize_message(request.payload, srv_type.Request)
        except Exception as error:  # rclpy raises bare exceptions on malformed CDR
            raise ValueError(f"service {request.service_name}: the request does not decode "
                             f"as {srv_type.__name__}: {error}") from None
        response = self._call(client, ros_request)
        self.get_logger().info(f"client {request.client_id} called {request.service_name}")
        return bytes(serialize_message(response))

    # --- client publish (ServerListener) -------------------------------------------------------

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        """Accept a client channel on a command topic, in cdr or json, typed Float64."""
        topic = channel.topic
        problem = None
        if topic not in self._commands:
            problem = f"topic {topic} is not one a client may publish " \
                      f"({', '.join(sorted(self._commands))})"
        elif channel.encoding not in ENCODINGS:
            problem = f"encoding {channel.encoding!r} is not supported"
        elif channel.schema_name not in ("std_msgs/msg/Float64", "std_msgs/Float64"):
            problem = f"{topic} takes std_msgs/msg/Float64, not {channel.schema_name}"
        if problem is not None:
            self.get_logger().warning(f"refused client {client.id} channel {channel.id}: "
                                      f"{problem}")
            self.server.publish_status(problem, foxglove.StatusLevel.Warning)
            return
        with self._lock:
            self._client_channels[(client.id, channel.id)] = channel
            if topic not in self._command_publishers:
                self._command_publishers[topic] = create_publisher(
                    self, TOPICS, self._commands[topic][1])
        self.get_logger().info(f"client {client.id} publishes {topic} ({channel.encoding})")

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        """Forget a client channel."""
        with self._lock:
            self._client_channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        """Publish a client's command if its channel is known and the value passes the checks."""
        with self._lock:
            channel = self._client_channels.get((client.id, client_channel_id))
        if channel is None:
            self._refuse(f"client {client.id} sent on channel {client_channel_id}, which it did "
                         "not advertise (or which was refused)")
            return
        value = decode_float64(channel.encoding, data)
        if value is None:
            self._refuse(f"client {client.id}: a message on {channel.topic} does not decode as "
                         f"std_msgs/msg/Float64 ({channel.encoding})")
            return
        check, _row = self._commands[channel.topic]
        if check.accept({"data": value}):
            self._command_publishers[channel.topic].publish(Float64(data=value))

    def _refuse(self, problem: str) -> None:
        self.get_logger().warning(f"dropped client input: {problem}", throttle_duration_sec=1.0)

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        """Nothing to do: channels log to every subscribed client."""

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        """Nothing to do."""

    # --- parameters (ServerListener) --------------------------------------------------------

    def _param_client(self, node: str, srv_type: type) -> Any:
        with self._lock:
            key = (node, srv_type)
            if key not in self._param_clients:
                service = {GetParameters: "get_parameters", SetParameters: "set_parameters",
                           ListParameters: "list_parameters"}[srv_type]
                self._param_clients[key] = self.create_client(srv_type, f"{node}/{service}")
            return self._param_clients[key]

    def _nodes(self) -> list[str]:
        names = []
        for name, namespace in self.get_node_names_and_namespaces():
            if name.startswith("_"):
                continue  # hidden nodes (the ros2 daemon)
            names.append(f"{namespace.rstrip('/')}/{name}")
        return sorted(set(names))

    def _get(self, node: str, names: list[str]) -> dict[str, RosParameterValue]:
        """Values by name; one declared without a value (or not at all) is left out."""
        client = self._param_client(node, GetParameters)
        response = self._call(client, GetParameters.Request(names=names))
        if len(response.values) == len(names):
            return dict(zip(names, response.values, strict=True))
        # rclpy answers all or nothing: ask one by one to keep those that have a value.
        values = {}
        for name in names:
            single = self._call(client, GetParameters.Request(names=[name]))
            if single.values:
                values[name] = single.values[0]
        return values

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        """Parameters by ``<node>.<name>``; all of every node's when no name is given."""
        wanted: dict[str, list[str]] = {}
        if param_names:
            for full in param_names:
                parts = split_parameter_name(full)
                if parts is not None:
                    wanted.setdefault(parts[0], []).append(parts[1])
        else:
            for node in self._nodes():
                try:
                    listed = self._call(self._param_client(node, ListParameters),
                                        ListParameters.Request())
                except RuntimeError as error:
                    self.get_logger().warning(f"parameters of {node}: {error}")
                    continue
                wanted[node] = sorted(listed.result.names)
        result = []
        for node, names in wanted.items():
            try:
                values = self._get(node, names)
            except RuntimeError as error:
                self.get_logger().warning(f"parameters of {node}: {error}")
                continue
            for name, value in values.items():
                parameter = to_foxglove_parameter(f"{node}.{name}", value)
                if parameter is not None:
                    result.append(parameter)
        return result

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        changed = [to_foxglove_parameter(f"{event.node}.{p.name}", p.value)
                   for p in [*event.new_parameters, *event.changed_parameters]]
        changed = [p for p in changed if p is not None]
        if changed and self.server is not None:
            self.server.publish_parameter_values(changed)

    def on_set_parameters(self, client: Client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        """Set through each node's service; a refusal goes back as a warning status."""
        by_node: dict[str, list[tuple[str, Any]]] = {}
        for parameter in parameters:
            parts = split_parameter_name(parameter.name)
            if parts is None:
                self._warn(client, f"parameter {parameter.name!r} is not <node>.<name>")
                continue
            by_node.setdefault(parts[0], []).append((parts[1], parameter.get_value()))
        for node, items in by_node.items():
            names = [name for name, _ in items]
            try:
                current = self._get(node, names)
                request = SetParameters.Request(parameters=[
                    ParameterMsg(name=name, value=to_ros_value(value, current.get(name)))
                    for name, value in items])
                response = self._call(self._param_client(node, SetParameters), request)
            except (RuntimeError, TypeError, ValueError) as error:
                self._warn(client, f"setting parameters of {node}: {error}")
                continue
            for name, outcome in zip(names, response.results, strict=False):
                if outcome.successful:
                    self.get_logger().info(f"client {client.id} set {node}.{name}")
                else:
                    self._warn(client, f"{node} refused {name}: {outcome.reason}")
        return self.on_get_parameters(client, [p.name for p in parameters], request_id)

    def _warn(self, client: Client, message: str) -> None:
        self.get_logger().warning(f"client {client.id}: {message}")
        self.server.publish_status(message, foxglove.StatusLevel.Warning)

    # --- bag ---------------------------------------------------------------------------------

    def _start_bag(self, path: Path) -> None:
        try:
            with BagReader(path) as reader:
                topics = [t for t in reader.topics if t.name not in self.config.exclude]
                definitions = reader.definitions()
                names = {t.name for t in topics}
                self._messages = [m for m in reader.messages() if m.topic in names]
        except BagError as error:
            raise ParameterError(f"bag: {error}") from None
        for topic in topics:
            definition = definitions.get(topic.type)
            if definition is None:
                self.get_logger().warning(f"not serving {topic.name}: no schema in the bag")
                continue
            self._channels[topic.name] = foxglove.Channel(
                topic.name, message_encoding="cdr", schema=foxglove.Schema(
                    name=topic.type, encoding=definition.encoding,
                    data=definition.text.encode()))
        self.playback = Playback([m.log_time_ns for m in self._messages])
        self.server = self._serve(
            name=f"kite_ros bag {path.name}", capabilities=[Capability.Time],
            playback_time_range=(self.playback.start_ns, self.playback.end_ns))
        self.get_logger().info(
            f"Foxglove WebSocket server on ws://{self.config.host}:{self.server.port} "
            f"(bag {path}: {len(self._messages)} messages, "
            f"{(self.playback.end_ns - self.playback.start_ns) / 1e9:.3f} s; paused)")
        self._playback_thread = threading.Thread(target=self._play, name="playback",
                                                 daemon=True)
        self._playback_thread.start()

    def on_playback_control_request(
            self, playback_control_request: PlaybackControlRequest) -> PlaybackState | None:
        """Play, pause, seek or change speed; the state is returned to the clients."""
        request = playback_control_request
        with self._lock:
            seeked = self.playback.command(request.playback_command == PlaybackCommand.Play,
                                           request.playback_speed, request.seek_time,
                                           time.monotonic())
            state = self._state(seeked, request.request_id)
        if seeked:
            self.server.broadcast_time(self.playback.current_ns)
        self.get_logger().info(
            f"playback: {state.status.name.lower()} at "
            f"{(state.current_time - self.playback.start_ns) / 1e9:.3f} s, "
            f"speed {state.playback_speed:g}{', seek' if seeked else ''}")
        return state

    def _state(self, seeked: bool, request_id: str | None) -> PlaybackState:
        return PlaybackState(status=self.playback.status(), current_time=self.playback.current_ns,
                             playback_speed=self.playback.speed, did_seek=seeked,
                             request_id=request_id)

    def _play(self) -> None:
        was_playing = False
        while not self._stop.wait(0.005):
            with self._lock:
                due = self.playback.due(time.monotonic())
                now_ns = self.playback.current_ns
                playing = self.playback.playing
            for index in due:
                message = self._messages[index]
                channel = self._channels.get(message.topic)
                if channel is not None:
                    channel.log(message.data, log_time=message.log_time_ns)
                if message.topic == self._pose_topic:
                    pose = deserialize_message(message.data, PoseStamped)
                    self.transforms.log(frame_transforms(pose), log_time=message.log_time_ns)
            if playing or due:
                self.server.broadcast_time(now_ns)
            if was_playing and not playing:
                with self._lock:
                    self.server.broadcast_playback_state(self._state(False, None))
            was_playing = playing

    def destroy_node(self) -> None:
        """Stop the playback thread and the server, then the node."""
        self._stop.set()
        if self._playback_thread is not None:
            self._playback_thread.join(timeout=1.0)
        if self.server is not None:
            self.server.stop()
            self.server = None
        super().destroy_node()


def decode_float64(encoding: str, data: bytes) -> float | None:
    """The ``data`` of a std_msgs/msg/Float64 in ``cdr`` or ``json``; None if it does not decode.

    CDR: a 4-byte encapsulation header (0x00 0x01: little endian, 0x00 0x00: big endian), two
    option bytes, then the float64 at offset 4 (aligned to 8 from the body start: no padding).
    """
    if encoding == "json":
        try:
            value = json.loads(data)
        except (ValueError, UnicodeDecodeError):
            return None
        if not isinstance(value, dict) or set(value) != {"data"} or \
                isinstance(value["data"], bool) or not isinstance(value["data"], (int, float)):
            return None
        return float(value["data"])
    if len(data) != 12 or data[0] != 0 or data[1] not in (0, 1):
        return None
    return float(struct.unpack("<d" if data[1] == 1 else ">d", data[4:12])[0])


def main(args: list[str] | None = None) -> int:
    """Entry point of ``kite-foxglove`` and ``ros2 run kite_ros foxglove``."""
    return run_node(FoxgloveBridgeNode, args, PARAMETERS, TOPICS)

