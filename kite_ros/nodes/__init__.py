"""Thin rclpy shells around the pure modules; the only part of kite_ros that imports rclpy.

:mod:`kite_ros.nodes.common` holds what they share (QoS, parameter descriptors and validation,
input checks, ``run_node``); each node is one module with a ``main`` entry point listed in
``setup.py``'s ``NODES``.
"""
