# Lagrangian float at 20 m with an upward-looking ADCP (scenario float_up): inertial tilt
# (a long keel), depth from its pressure sensor, no GPS.
ahrs_node:
  ros__parameters:
    accel_noise_density: 9.81e-4   # the simulated MEMS accelerometer: 100 ug/sqrt(Hz) (adaptive heave)
    publish_decimation: 5
    tilt_time_constant_s: 100.0
    heading_time_constant_s: 200.0

spectrum_node:
  ros__parameters:
    window_s: 600.0
    update_s: 60.0
    platform_depth_m: 20.0         # the heave it measures is the orbit at 20 m, not the surface
    gamma: inertial

correction_node:
  ros__parameters:
    platform_depth_m: 20.0         # used until a pressure message arrives
    propulsion_mps: 0.0
    gamma: inertial
    reference: relative
