# Tuned 'pi' configuration from 'clutch_ros tune' (docs/tuning.md).
#   clutch_ros sim --controller pi --params-file config/tuned/pi.yaml
# study: default (16 scenarios, 4.0 s launches), 100 trials, sampler tpe, seed 0
# objective: mean per-launch cost (lock-up time/1 s + energy/5 kJ + peak jerk/10 m/s^3
#   + post-lock T_s peak-to-peak/200 Nm + penalties for stall, no lock-up, engine floor, infeasible steps)
# default objective: 7.5029; tuned objective: 5.79914
# tuned: {"controller.clamp_rate": 453.35623717517285, "controller.stall_guard_gain": 1.9889079269129848, "controller.stall_guard_horizon": 0.2230675817004768, "controller.stall_guard_speed": 73.89263088135068, "pi.pi_launch_speed_slew": 105.8055638643818, "pi.pi_speed_ki": 1.9314147788090479, "pi.pi_speed_kp": 1.1237583662483206, "pi.pi_torque_feedforward": 0.9862335060005283, "reference.launch_speed_min": 127.86900985349497, "reference.launch_speed_span": 27.424996405412745}
# provenance: clutch_ros 0.1.0, git 964a8419881e4da8015a641ef67c4eca0dd96703, 2026-12-16T21:22:20+00:00
# command: clutch_ros tune --controller pi --trials 100 --seed 0 --json --out config/tuned/pi.yaml
controller:
  ros__parameters:
    strategy: "pi"
    stall_guard_speed: 73.89263088135068
    stall_guard_horizon: 0.2230675817004768
    stall_guard_gain: 1.9889079269129848
    clamp_rate: 453.35623717517285
    pi_launch_speed_slew: 105.8055638643818
    pi_speed_ki: 1.9314147788090479
    pi_speed_kp: 1.1237583662483206
    pi_torque_feedforward: 0.9862335060005283
reference:
  ros__parameters:
    launch_speed_min: 127.86900985349497
    launch_speed_max: 155.29400625890773
