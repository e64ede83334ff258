# Tuned 'pwlq' configuration from 'clutch_ros tune' (docs/tuning.md).
#   clutch_ros sim --controller pwlq --params-file config/tuned/pwlq.yaml
# study: default (16 scenarios, 4.0 s launches), 60 trials, sampler tpe, seed 0
# objective: mean per-launch cost (lock-up time/1 s + energy/5 kJ + peak jerk/10 m/s^3
#   + post-lock T_s peak-to-peak/200 Nm + penalties for stall, no lock-up, engine floor, infeasible steps)
# default objective: 39.9822; tuned objective: 14.8845
# tuned: {"controller.clamp_rate": 151.12888708258967, "controller.stall_guard_gain": 0.6727103871723896, "controller.stall_guard_horizon": 0.06972978178884369, "controller.stall_guard_speed": 143.64363578523046, "synthesis.q_slip_shaft_torque": 0.6194144681667915, "synthesis.q_slip_slip": 0.6674056062635357, "synthesis.q_slip_twist_rate": 0.13285189849431836, "synthesis.r_slip_clutch": 0.22448349277448174}
# provenance: clutch_ros 0.1.0, git 964a8419881e4da8015a641ef67c4eca0dd96703, 2026-12-16T21:20:39+00:00
# command: clutch_ros tune --controller pwlq --trials 60 --seed 0 --json --out config/tuned/pwlq.yaml
controller:
  ros__parameters:
    strategy: "pwlq"
    stall_guard_speed: 143.64363578523046
    stall_guard_horizon: 0.06972978178884369
    stall_guard_gain: 0.6727103871723896
    clamp_rate: 151.12888708258967
    pwlq_gains_file: "config/tuned/pwlq_gains.json"
