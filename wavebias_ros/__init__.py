"""wavebias_ros: wave-induced ADCP bias correction for small moving platforms.

The physics core (every module here except ``wavebias_ros.nodes`` and the ROS glue)
never imports rclpy: pure functions and small classes over numpy arrays.
Equation numbers refer to Shcherbina & D'Asaro, "Wave-induced biases in ADCP
measurements from quasi Lagrangian platforms" (the paper, ``docs/physics.md``).
"""
__version__ = '0.1.0'
