# AUV at 10 m and 1.5 m/s through the water with up- and downward-looking heads on one
# ping topic (scenario auv_propelled): intermediate tilt response gamma = -0.5, pressure.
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
    platform_depth_m: 10.0
    gamma: '-0.5'
    propulsion_mps: 1.5
    # in shallow water (water_depth_m > 0) a vehicle that holds its depth on its pressure sensor
    # follows the isobar, not the material surface: set vertical_path: isobar here and below
    # (docs/derivations.md, "The vertical path"; the two are the same in deep water)

correction_node:
  ros__parameters:
    platform_depth_m: 10.0
    propulsion_mps: 1.5
    gamma: '-0.5'
    reference: relative
    # vertical_path: isobar      # with water_depth_m, for a depth-holding vehicle (above)
