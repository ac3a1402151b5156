"""kite_ros: simulation and control of a single-line kite over ROS 2.

The tree shows the architecture:

- :mod:`kite_ros.model`      the paper's 2-DOF Lagrangian model (parameters, equations of motion,
  equilibria, linear stability, time integration, pose), pure Python;
- :mod:`kite_ros.aero`       aerodynamic coefficient models C_N(α), x_COP(α);
- :mod:`kite_ros.wind`       wind profiles and the anemometer model;
- :mod:`kite_ros.actuator`, :mod:`kite_ros.simulation`, :mod:`kite_ros.lockstep`  the bridle
  motor, one kite stepped in time, the stamp-ordered wind samples of a lockstep run;
- :mod:`kite_ros.control`    a package of control laws behind one protocol (``ControlLaw``,
  ``make_law``, ``LAWS``), one module per law (``open_loop``: the paper's law of section 6,
  ``pid``, ``lqr``, ``nmpc``), and ``fly``, the closed loop on the simulated kite;
- :mod:`kite_ros.nodes`      thin rclpy shells: simulator, wind, controller, recorder, player;
- :mod:`kite_ros.recording`  rosbag2/MCAP storage, no ROS runtime needed; :mod:`kite_ros.bag_ros`
  its rclpy side (message classes, QoS, decoding);
- :mod:`kite_ros.analysis`   the paper's figures and tables (``kite-analyze``);
- :mod:`kite_ros.bringup`, :mod:`kite_ros.scenario`  the orchestrator of node processes and the
  main job (``kite-scenario``); :mod:`kite_ros.ctl`  ``kite-ctl``, a small ros2cli;
- :mod:`kite_ros.ros_env`    the loopback-only ROS environment.

rclpy is imported by :mod:`kite_ros.nodes`, :mod:`kite_ros.bag_ros` and :mod:`kite_ros.ctl`, and
lazily (inside the functions that need it) by :mod:`kite_ros.bringup`, :mod:`kite_ros.scenario`
and :mod:`kite_ros.analysis.recorded` (through ``bag_ros``, to decode a bag's messages). The
physics and storage modules (``model``, ``aero``, ``wind``, ``actuator``, ``simulation``,
``lockstep``, ``control``, ``recording``) import no ROS.
"""
