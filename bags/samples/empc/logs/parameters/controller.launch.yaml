/**:
  ros__parameters:
    strategy: empc
/controller:
  ros__parameters:
    strategy: empc
