# Tuned 'pwlq_integral' configuration from 'clutch_ros tune' (docs/tuning.md).
#   clutch_ros sim --controller pwlq_integral --params-file config/tuned/pwlq_integral.yaml
# study: default (16 scenarios, 4.0 s launches), 40 trials, sampler tpe, seed 0
# objective: mean per-launch cost (lock-up time/1 s + energy/5 kJ + peak jerk/10 m/s^3
#   + post-lock T_s peak-to-peak/200 Nm + penalties for stall, no lock-up, engine floor, infeasible steps)
# default objective: 28.8331; tuned objective: 4.4503
# tuned: {"controller.clamp_rate": 635.5250372757981, "controller.stall_guard_gain": 0.7684657087512194, "controller.stall_guard_horizon": 0.35111232057394437, "controller.stall_guard_speed": 125.04663409109855, "synthesis.q_slip_shaft_torque": 0.19272026579572316, "synthesis.q_slip_slip": 0.11116882108138493, "synthesis.q_slip_twist_rate": 1.4023321246438671, "synthesis.r_slip_clutch": 0.37175167372788925}
# provenance: clutch_ros 0.1.0, git 43bd9e84de867a5e09d511ad94e01164dd5868bc, 2026-12-16T21:28:50+00:00
# command: clutch_ros tune --controller pwlq_integral --trials 40 --seed 0 --json --out config/tuned/pwlq_integral.yaml
controller:
  ros__parameters:
    strategy: "pwlq_integral"
    stall_guard_speed: 125.04663409109855
    stall_guard_horizon: 0.35111232057394437
    stall_guard_gain: 0.7684657087512194
    clamp_rate: 635.5250372757981
    pwlq_gains_file: "config/tuned/pwlq_integral_gains.json"
