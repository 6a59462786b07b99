# Default parameters of the positioning graph (a standard ROS 2 parameters file:
# `--ros-args --params-file`, or `ros2 launch piezo_bringup positioning.launch.py params_file:=...`).
# "/**" applies to every node in any namespace; a node ignores keys it does not declare. A
# node-specific section ("/**/feedforward") wins over "/**" and over `-p name:=value` given with
# this file: to change one value for one node, write your own file with that node's section and
# pass it after this one (README, "Running on a real ROS 2 install").
#
# What the graph's shape implies (real time or batch, who waits for whom, which model the
# feedforward inverts) is not set here: the launch file and piezo-launch derive it from their
# arguments (piezo_bringup.graph).
/**:
  ros__parameters:
    # 63 kS/s: a whole number of samples per period at every Table 3 frequency
    # (63000 = LCM of 10, 25, ..., 250 Hz), 21 samples per cycle of the 3.05 kHz mode,
    # 13 of the 4.88 kHz amplifier pole; Nyquist (31.5 kHz) is above every pole and zero.
    sample_rate_hz: 63000.0
    # 1024 samples = 16.3 ms per block: about 61 blocks/s, small enough for low latency,
    # large enough that per-message overhead is a few per cent of a core.
    block_size: 1024

/**/trajectory_generator:
  ros__parameters:
    trajectory: triangle
    frequency_hz: 10.0
    amplitude_um: 2.0
    harmonics: 3

/**/feedforward:
  ros__parameters:
    error_weight_q: 1.0
    input_weight_r: 0.0

/**/amplifier:
  ros__parameters:
    output_voltage_limit_v: 300.0
    output_current_limit_a: 0.1
    load_capacitance_f: 1.5e-08

/**/tube_sim:
  ros__parameters:
    hysteresis_enabled: true
    sensor_noise_rms: 0.02

/**/tracking_monitor:
  ros__parameters:
    range_um: 4.0
    discard_periods: 2
