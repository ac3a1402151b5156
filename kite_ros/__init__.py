"""kite_ros: simulation and control of a single-line kite over ROS 2.

The tree shows the architecture:

- :mod:`kite_ros.model`      the paper's 2-DOF Lagrangian model (parameters, equations of motion,
  equilibria, linear stability, time integration, pose), pure Python;
- :mod:`kite_ros.aero`       aerodynamic coefficient models C_N(α), x_COP(α);
- :mod:`kite_ros.wind`       wind profiles and the anemometer model;
- :mod:`kite_ros.control`    control laws (the paper's open-loop law of section 6);
- :mod:`kite_ros.nodes`      thin rclpy shells: simulator, wind, controller, recorder, player;
- :mod:`kite_ros.recording`  rosbag2/MCAP storage, no ROS runtime needed;
- :mod:`kite_ros.analysis`   the paper's figures and tables.

Only :mod:`kite_ros.nodes` imports rclpy.
"""
