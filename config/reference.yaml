# Drive-shaft torque reference (clutch_ros.control.reference.ReferenceParams), node 'reference'.
# The defaults: an S-curve to 1000 Nm in 0.8 s, about 100 Nm of engine torque once locked.
reference:
  ros__parameters:
    profile: s_curve          # s_curve | pedal | step
    target_torque: 1000.0     # Nm, s_curve and step
    rise_time: 0.8            # s, stretched if the limits below need it
    step_smoothing: 0.05      # s, duration of the smoothed step
    start_delay: 0.0          # s after the launch start
    pedal: 0.85               # used when nothing is published on /driver/pedal
    torque_rate_max: 3000.0   # Nm/s, limit on r'
    torque_accel_max: 12000.0 # Nm/s^2, limit on r''
    filter_bandwidth: 15.0    # rad/s, four-fold pole of the pedal filter
    accel_max: 4.0            # m/s^2 at full pedal, before the engine bound
    torque_reserve: 0.9       # share of the full-load engine torque the pedal map may claim
    launch_speed_min: 157.07963267948966   # rad/s (1500 rpm) at zero pedal
    launch_speed_max: 209.43951023931953   # rad/s (2000 rpm) at full pedal
