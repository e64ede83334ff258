# Plant parameters at their defaults. Pass with --params-file; a '/**' section applies to every node,
# so the reference and controller read the same vehicle as their nominal model.
/**:
  ros__parameters:
    engine_inertia: 0.184
    driveline_inertia: 1.1828
    wheel_inertia: 1.35
    vehicle_mass: 1145.0
    wheel_radius: 0.281
    shaft_stiffness: 6000.0
    shaft_damping: 42.0
    gear_ratio: 13.894
    clutch_mu: 0.2
    engine_tau: 0.1
    clutch_mu_nominal: 0.2
    static_friction_ratio: 1.2
    clutch_radius: 0.1
    clutch_torque_max: 195.0
    clutch_rate_max: 780.0
    clutch_actuator_tau: 0.02
    engine_torque_max: 130.0
    engine_torque_min: -15.0
    engine_curve_speed: [52.36, 73.3, 104.72, 209.44, 366.52, 575.96, 680.68, 733.04]
    engine_curve_factor: [0.6, 0.78, 0.95, 1.0, 1.0, 0.9, 0.75, 0.0]
    idle_speed: 83.7758040957278
    idle_gain: 2.0
    stall_speed: 52.35987755982988
    engine_friction: 10.0
    plant_model: reduced
    damper_stiffness_1: 100.0
    damper_stiffness_2: 1000.0
    damper_angle_1: 0.05235987755982989
    damper_damping: 1.0
    disc_inertia: 0.01
    tyre_b: 10.0
    tyre_c: 1.9
    tyre_d: 1.0
    tyre_e: 0.97
    tyre_relaxation_length: 0.3
    drive_axle_load_fraction: 0.6
    drag_area: 0.65
    air_density: 1.2
    rolling_resistance: 0.012
    grade: 0.0
    gravity: 9.81
    initial_engine_speed: 209.43951023931953
    initial_vehicle_speed: 0.0
    sample_time: 0.01
plant:
  ros__parameters:
    mode: realtime
    command_timeout: 0.05
    duration: 0.0
    open_loop: false
    wait_for_subscribers: 1
    start_timeout: 60.0
    disturbance_start: 0.0
    disturbance_duration: 0.0
    disturbance_engine_torque: 0.0
    disturbance_clutch_torque: 0.0
    thread_priority: 50
