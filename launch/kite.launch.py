"""ROS 2 launch file of the section-6 gust scenario, for a real ROS 2 install with launch_ros.

    ros2 launch kite_ros kite.launch.py [record:=false] [realtime:=true] [gust_start:=30.0]

It starts the executables ``kite-scenario`` starts, with the same parameter files
(``config/scenario_section6_gust.yaml`` for simulator and controller,
``config/wind_section6_gust.yaml`` for the wind) and overrides (``kite_ros.scenario.node_specs``
is the reference): the simulator in lockstep is the clock, the controller answers every tick.
Unlike ``kite-scenario`` it neither orders the start-up nor ends the run: the lockstep
simulator holds its first tick until it sees the controller and the wind (plus
``lockstep_start_delay_s``), and the run goes on until Ctrl-C.

It cannot run on the development machines: ``launch`` and ``launch_ros`` are not on PyPI, and
the project's venv has neither. There, ``kite-scenario`` (``make run``, module
``kite_ros.scenario`` over ``kite_ros.bringup``) does the bring-up. setup.py installs this file
to ``share/kite_ros/launch``. Set the loopback variables of ``kite_ros.ros_env`` (or your site's)
before ``ros2 launch``: the nodes only default them for themselves.
"""

from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

RATE_HZ = 20.0
PERIOD_S = 1.0 / RATE_HZ


def generate_launch_description() -> LaunchDescription:
    """The four nodes of the scenario (the recorder optional)."""
    config = FindPackageShare("kite_ros")
    scenario = [config, "/config/scenario_section6_gust.yaml"]
    wind = [config, "/config/wind_section6_gust.yaml"]
    realtime = LaunchConfiguration("realtime")
    return LaunchDescription([
        DeclareLaunchArgument("record", default_value="true",
                              description="record every topic to bags/kite_<date>-<time>"),
        DeclareLaunchArgument("realtime", default_value="false",
                              description="no faster than the wall clock"),
        DeclareLaunchArgument("gust_start", default_value="30.0",
                              description="start of the gust, s of sim time"),
        Node(package="kite_ros", executable="recorder", name="recorder", output="screen",
             condition=IfCondition(LaunchConfiguration("record"))),
        Node(package="kite_ros", executable="controller", name="controller", output="screen",
             parameters=[scenario, {"use_sim_time": True, "lockstep": True,
                                    "lockstep_wind_period_s": PERIOD_S}]),
        Node(package="kite_ros", executable="wind", name="wind", output="screen",
             parameters=[wind, {"use_sim_time": True, "rate_hz": RATE_HZ,
                                "t_start": LaunchConfiguration("gust_start")}]),
        Node(package="kite_ros", executable="simulator", name="simulator", output="screen",
             parameters=[scenario, {
                 "clock_mode": "sim", "lockstep": True, "publish_rate_hz": RATE_HZ,
                 "sim_start_time_s": 1.0, "lockstep_wind_period_s": PERIOD_S,
                 "lockstep_timeout_s": 3600.0, "lockstep_start_delay_s": 2.0,
                 "real_time_factor": PythonExpression(["1.0 if '", realtime,
                                                       "' == 'true' else 0.0"])}]),
    ])
