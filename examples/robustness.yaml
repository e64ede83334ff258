# Robustness of every launch controller to the clutch friction coefficient.
#   clutch_ros sweep examples/robustness.yaml --out bags/robustness.csv
# The controllers are designed for the nominal mu = 0.2 (clutch_mu_nominal);
# only the plant's true friction coefficient changes. Expected (paper section
# 3.4.3): PWLQ locks earlier at higher mu, keeps slipping below the nominal mu
# without integral action, and locks up with it.
name: robustness
duration: 4.0
controllers: [pi, pwlq, pwlq_paper, pwlq_integral, empc, mpc]
grid:
  mu: 0.1:0.5:9
fixed:
  plant: reduced
metrics: [lockup_time_s, dissipated_energy_kJ, final_slip_rpm, min_engine_rpm, max_abs_jerk_mps3,
          post_lock_ts_p2p_Nm]
