# Linear study: the tube without hysteresis, a noiseless sensor, truth = model, and the
# optimal inverse with R = 0 (the exact inverse). Feedforward then tracks to the ADC's
# quantisation, and DC-gain input shows the pure vibration error of the linear model.
#   piezo-experiment table3 --params linear.yaml --out out/linear
/**/feedforward:
  ros__parameters:
    error_weight_q: 1.0
    input_weight_r: 0.0

/**/tube_sim:
  ros__parameters:
    hysteresis_enabled: false
    sensor_noise_rms: 0.0
    truth_resonance_shift: 0.0
    truth_damping_scale: 1.0
    truth_gain_error: 0.0
