# Default parameters of the positioning graph (a standard ROS 2 parameters file:
# `--ros-args --params-file`, or `ros2 launch piezo_bringup positioning.launch.py params_file:=...`).
# "/**" applies to every node in any namespace; a node ignores keys it does not declare.
/**:
  ros__parameters:
    # 63 kS/s: a whole number of samples per period at every Table 3 frequency
    # (63000 = LCM of 10, 25, ..., 250 Hz), 21 samples per cycle of the 3.05 kHz mode,
    # 13 of the 4.88 kHz amplifier pole; Nyquist (31.5 kHz) is above every pole and zero.
    sample_rate_hz: 63000.0
    # 1024 samples = 16.3 ms per block: about 61 blocks/s, small enough for low latency,
    # large enough that per-message overhead is a few per cent of a core.
    block_size: 1024
    block_period_samples: 1024
    frequency_hz: 10.0

/**/trajectory_generator:
  ros__parameters:
    trajectory: triangle
    amplitude_um: 2.0
    harmonics: 3
    realtime: false
    wait_for_subscribers: 2      # feedforward and tracking_monitor
    wait_for_topics: [amplifier_input, drive]

/**/feedforward:
  ros__parameters:
    mode: dc_gain
    model_file: table1_voltage
    error_weight_q: 1.0
    input_weight_r: 0.0

/**/amplifier:
  ros__parameters:
    drive_mode: voltage
    output_voltage_limit: 300.0
    output_current_limit: 0.1
    load_capacitance_f: 1.5e-08

/**/tube_sim:
  ros__parameters:
    hysteresis_enabled: true
    sensor_noise_rms: 0.02
    realtime: false

/**/tracking_monitor:
  ros__parameters:
    range_um: 4.0
    discard_periods: 2
