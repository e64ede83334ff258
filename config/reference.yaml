# Drive-shaft torque reference, node 'reference'; docs/parameters.md lists every parameter with its default.
# The default profile: an S-curve to 1000 Nm in 0.8 s, about 100 Nm of engine torque once locked.
# 'pedal' follows /driver/pedal (or the 'pedal' parameter); 'step' is a smoothed step to target_torque.
reference:
  ros__parameters:
    profile: s_curve          # s_curve | pedal | step
