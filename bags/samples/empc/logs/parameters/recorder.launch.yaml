/**:
  ros__parameters:
    bag: bags/samples/empc
    run_config: '{"controller": "empc", "duration": 3.0, "mu": null, "plant": "reduced",
      "mode": "lockstep", "engine_rpm": null, "params_files": [], "version": "0.1.0"}'
    ready_topics:
    - /clutch/command
    - /driveline/reference
    - /controller/status
/recorder:
  ros__parameters:
    bag: bags/samples/empc
    run_config: '{"controller": "empc", "duration": 3.0, "mu": null, "plant": "reduced",
      "mode": "lockstep", "engine_rpm": null, "params_files": [], "version": "0.1.0"}'
    ready_topics:
    - /clutch/command
    - /driveline/reference
    - /controller/status
