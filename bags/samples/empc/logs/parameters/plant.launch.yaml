/**:
  ros__parameters:
    mode: lockstep
    duration: 3.0
    plant_model: reduced
    open_loop: false
    wait_for_subscribers: 2
/plant:
  ros__parameters:
    mode: lockstep
    duration: 3.0
    plant_model: reduced
    open_loop: false
    wait_for_subscribers: 2
