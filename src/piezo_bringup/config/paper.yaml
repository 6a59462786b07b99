# The paper's rig as best we can infer it (README, "The paper scenario").
/**/feedforward:
  ros__parameters:
    error_weight_q: 1.0
    input_weight_r: 1.0e-4

/**/tube_sim:
  ros__parameters:
    hysteresis_enabled: true
    sensor_noise_rms: 0.02
