# Tuned 'empc' configuration from 'clutch_ros tune' (docs/tuning.md).
#   clutch_ros sim --controller empc --params-file config/tuned/empc.yaml
# study: default (16 scenarios, 4.0 s launches), 40 trials, sampler tpe, seed 0
# objective: mean per-launch cost (lock-up time/1 s + energy/5 kJ + peak jerk/10 m/s^3
#   + post-lock T_s peak-to-peak/200 Nm + penalties for stall, no lock-up, engine floor, infeasible steps)
# default objective: 11.1242; tuned objective: 3.90192
# tuned: {"controller.clamp_rate": 213.17605475753547, "controller.stall_guard_gain": 0.9083789959836243, "controller.stall_guard_horizon": 0.09011431091930876, "controller.stall_guard_speed": 121.97494801407134}
# provenance: clutch_ros 0.1.0, git 43bd9e84de867a5e09d511ad94e01164dd5868bc, 2026-12-16T21:30:41+00:00
# command: clutch_ros tune --controller empc --trials 40 --seed 0 --json --out config/tuned/empc.yaml
controller:
  ros__parameters:
    strategy: "empc"
    stall_guard_speed: 121.97494801407134
    stall_guard_horizon: 0.09011431091930876
    stall_guard_gain: 0.9083789959836243
    clamp_rate: 213.17605475753547
