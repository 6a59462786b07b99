# The paper's rig as best we can infer it (README, "The paper scenario": the evidence
# for every number). Use with: piezo-experiment table3 --params paper.yaml (the default
# of demo, table3 and report), or --params-file on any node.

/**/feedforward:
  ros__parameters:
    # Eq. 7-8: Q = 1; R = 1e-4 (um/V)^2 at low frequency (0.1 % of |G(0)|^2: no DC
    # error), growing as (f / 150 Hz)^4 above, as Sec. 2.2.1 trades tracking for input
    # size: the inverse no longer asks for large inputs at the anti-resonance near 403 Hz
    # (the model's zeros), where a model error would turn them into vibration.
    error_weight_q: 1.0
    input_weight_r: 1.0e-4
    r_corner_hz: 150.0
    r_order: 2

/**/tube_sim:
  ros__parameters:
    hysteresis_enabled: true
    # Kaman SMU 9000 at full bandwidth: 30 nm rms, 0.75 % of the 4 um range; the floor
    # the paper's charge + feedforward column sits on at 10-25 Hz (0.996 %, 0.877 %).
    sensor_noise_rms: 0.03
    # Identification error (Sec. 3.3.2-3: "vibrations still exist due to modeling
    # errors"): the true tube modes 1 % lower and 30 % more damped than Tables 1-2,
    # the size of the difference between the two tables' shared modes.
    truth_resonance_shift: -0.01
    truth_damping_scale: 1.3
