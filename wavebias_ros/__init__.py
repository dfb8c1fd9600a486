"""wavebias_ros: wave-induced ADCP bias correction for small moving platforms.

The physics core (the modules directly in this folder) never imports rclpy nor anything of
``wavebias_ros.ros`` (the ROS 2 shell) or ``wavebias_ros.cli`` (the command line): pure functions and small classes over numpy arrays.
Equation numbers refer to Shcherbina & D'Asaro, "Wave-induced biases in ADCP
measurements from quasi Lagrangian platforms" (the paper, ``docs/physics.md``).
"""
__version__ = '0.1.0'
