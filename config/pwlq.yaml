# PWLQ synthesis (clutch_ros synthesize-pwlq --config config/pwlq.yaml --out clutch_ros/data/pwlq_gains.json).
# Diagonal weights on x = [w_e - w_c, w_c/i - w_v, T_s, T_e] (rad/s, rad/s, Nm, Nm) and
# u = [T_c, T_e_hat] (Nm). The paper's Q_1, Q_2, R_1, R_2 (section 3.4.3) are
#   q_slip  [2e-3, 1e3, 2.5e3, 1e-4]   q_stick [1e-4, 1e4, 2.5e4, 1e-2]
#   r_slip  [2.5e-3, 5e-2]             r_stick [2.5e-3, 2.5e-3]
# The gains file also records the synthesis with those weights, for comparison.
pwlq_synthesis:
  ros__parameters:
    q_slip: [0.05, 30.0, 2.5, 1.0e-4]
    q_stick: [1.0e-4, 1.0e+4, 2.5e+4, 1.0e-2]
    r_slip: [20.0, 5.0e-2]
    r_stick: [2.5e-3, 2.0e+4]
    actuator_model: true
    q_clutch: 0.0
    q_integral: [0.05, 0.005]
    sample_time: 0.01
    lock_band: 0.5
    launch_slip_speed: 209.43951023931953
    state_scale: [100.0, 1.0, 100.0, 10.0, 10.0]
    input_scale: [10.0, 10.0]
    retune_reason: >-
      Sampled at 100 Hz against the clutch actuator (20 ms lag, 780 Nm/s), the paper's weights fail in three
      measured ways. (1) Slip closes at the slow closed-loop pole 1.09 1/s (gain 0.2 Nm per rad/s on T_e_hat):
      the design model enters the stick band 5.6 s after a launch from 2000 rpm, so the slip weight is 25 times
      the paper's (0.05). (2) The T_s and twist-rate weights against the cheap clutch input make the clutch loop
      deadbeat, whose gain margin is 2: with the actuator lag it oscillates at mu 0.25 and above, so x2 and x3
      weigh 30 and 2.5, R_1(T_c) is 20, and the actuator lag is a design state. (3) With R_2(T_e_hat) = 2.5e-3
      the stick law asks for hundreds of Nm of engine torque per rad/s of shaft twist rate; saturated at the
      engine limits it limit-cycles with 3600 Nm peak to peak, so R_2(T_e_hat) is 2e4.
