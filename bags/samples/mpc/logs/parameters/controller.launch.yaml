/**:
  ros__parameters:
    strategy: mpc
/controller:
  ros__parameters:
    strategy: mpc
