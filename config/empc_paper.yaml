# The paper's launch MPC design (section 3.3, Fig. 4): infinity norm over the stacked state errors,
# Q = P_N = diag(0, 1, 300, 0.1), everything else as config/empc.yaml (the full reference, r'/k_s included).
# Build: clutch_ros build-empc --config config/empc_paper.yaml --out clutch_ros/data/empc_n2_paper.npz
/**:
  ros__parameters:
    # prediction horizon N (samples)
    horizon: 2
    # stage cost: infinity norm over the stacked state errors (LP, paper), weighted 1-norm (LP, a sum of
    # per-state errors) or squared 2-norm (QP)
    cost: "inf"
    # diagonal of Q
    state_weight: [0.0, 1.0, 300.0, 0.1]
    # diagonal of the terminal weight P_N
    terminal_weight: [0.0, 1.0, 300.0, 0.1]
    # diagonal of R on the input moves
    input_rate_weight: [0.0, 0.0]
    # weight rho of the state-constraint slack
    slack_weight: 10000.0
    # state constraints softened by a slack (false: hard, the problem can be infeasible)
    soft_constraints: true
    # exact-regularisation weight on the scaled input moves
    regularization: 0.001
    # stick band eta of the mode switch (eq 19) (rad/s)
    stick_band: 0.5
    # minimum engine speed w_e,min the launch must respect (rad/s); 1100 rpm, docs/mpc_design.md
    engine_speed_min: 115.19173063162575
    # back-off added to w_e,min in the soft state constraint, for the engine lag and actuator dynamics the design model omits (rad/s)
    engine_speed_margin: 6.283185307179586
    # u_min = [T_c, T_e] (Nm)
    input_min: [0.0, 0.0]
    # u_max = [T_c, T_e] (Nm)
    input_max: [195.0, 120.0]
    # lower rate limit of [T_c, T_e] (Nm/s)
    input_rate_min: [-780.0, -1000.0]
    # upper rate limit of [T_c, T_e] (Nm/s)
    input_rate_max: [780.0, 1000.0]
    # sample time t_s of the design model (s)
    sample_time: 0.01
    # lower corner of the parameter box, in the order of PARAMETER_NAMES
    parameter_min: [60.0, -20.0, -8.0, -1000.0, 0.0, 0.0, 0.0, -3000.0]
    # upper corner of the parameter box, in the order of PARAMETER_NAMES
    parameter_max: [700.0, 450.0, 8.0, 3500.0, 195.0, 120.0, 2000.0, 3000.0]
