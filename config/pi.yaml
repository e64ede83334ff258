# PI launch controller (paper section 4, Fig. 7): strategy 'pi'.
#   ros2 run clutch_ros controller --ros-args --params-file config/pi.yaml
#   clutch_ros sim --controller pi --params-file config/pi.yaml
# The values equal the defaults of clutch_ros.control.pi.PiParams.
/**:
  ros__parameters:
    strategy: pi
    pi_speed_kp: 1.84
    pi_speed_ki: 3.7
    pi_clutch_speed_filter: 0.02
    pi_torque_feedforward: 1.0
    pi_engine_inertia_compensation: false
