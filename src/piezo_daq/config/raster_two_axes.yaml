# daq_driver for a two-axis raster: x and y in one AO task and one AI task (one clock, aligned indices).
# Each axis is a namespace with its own generator and feedforward (fast triangle in x, slow ramp or
# staircase in y); the driver subscribes /piezo_x/amplifier_input and /piezo_y/amplifier_input and
# publishes /piezo_x/measured_position and /piezo_y/measured_position (and drive_limits in each).
/**/daq_driver:
  ros__parameters:
    axes: [/piezo_x, /piezo_y]  # channel order: x on ao0/ai0, y on ao1/ai1
    ao_channel: ao0:1
    ai_channel: ai0:1
    device: Dev1
    grpc_address: ''
/piezo_x/trajectory_generator:
  ros__parameters:
    trajectory: triangle
    frequency_hz: 50.0
/piezo_y/trajectory_generator:
  ros__parameters:
    trajectory: staircase
    frequency_hz: 0.78125       # 64 lines per frame, one line per 50 Hz period
    steps: 64
