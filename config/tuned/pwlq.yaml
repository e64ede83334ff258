# Tuned 'pwlq' configuration from 'clutch_ros tune' (docs/tuning.md).
#   clutch_ros sim --controller pwlq --params-file config/tuned/pwlq.yaml
# study: default (16 scenarios, 4.0 s launches), 120 trials, sampler tpe, seed 0
# objective: mean per-launch cost (lock-up time/1 s + energy/5 kJ + peak jerk/10 m/s^3
#   + post-lock T_s peak-to-peak/200 Nm + penalties for stall, no lock-up, engine floor, infeasible steps)
# default objective: 39.9822; tuned objective: 14.0198
# tuned: {"controller.clamp_rate": 127.77345537683908, "controller.stall_guard_gain": 0.8210562584138921, "controller.stall_guard_horizon": 0.10281441826160902, "controller.stall_guard_speed": 156.05093632629118, "synthesis.q_slip_shaft_torque": 0.8554747960542938, "synthesis.q_slip_slip": 0.7569434600909276, "synthesis.q_slip_twist_rate": 0.12469219335074953, "synthesis.r_slip_clutch": 0.19331031287167752}
# provenance: clutch_ros 0.1.0, git c4a7d1c094d7fd588068185c17040ad4439b4750-dirty, 2026-12-16T21:48:38+00:00
# command: clutch_ros tune --controller pwlq --trials 120 --seed 0 --storage sqlite:////tmp/work/tune16.db --json --out config/tuned/pwlq.yaml
controller:
  ros__parameters:
    strategy: "pwlq"
    stall_guard_speed: 156.05093632629118
    stall_guard_horizon: 0.10281441826160902
    stall_guard_gain: 0.8210562584138921
    clamp_rate: 127.77345537683908
    pwlq_gains_file: "config/tuned/pwlq_gains.json"
