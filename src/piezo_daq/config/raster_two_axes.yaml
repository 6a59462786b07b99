# daq_driver for a two-axis raster: x and y in one AO task and one AI task (one clock, aligned indices).
# Each axis is a namespace with its own generator and feedforward: x plays the raster's fast axis
# (trajectory: raster_fast), y its slow axis (raster_slow), both from the same raster_* values, so
# x[n] and y[n] are one raster's two axes at every sample n. The driver subscribes
# /piezo_x/amplifier_input and /piezo_y/amplifier_input and publishes /piezo_x/measured_position
# and /piezo_y/measured_position (and drive_limits in each). The AFM's z signal on ai2 is read in the
# same AI task, tick for tick, and published as /piezo_z/topography (height, um), where probe_sim
# publishes it in simulation: topography[n] belongs to measured_position[n] of both axes. The
# emulator reads a sample there with `daq_emulator --axes /piezo_x,/piezo_y --height-channel ai2`
# (the sample: the probe_sim sections of the same parameter files, for /piezo_z).
/**/daq_driver:
  ros__parameters:
    axes: [/piezo_x, /piezo_y]  # channel order: x on ao0/ai0, y on ao1/ai1
    ao_channel: ao0:1
    ai_channel: ai0:1
    height_channel: ai2         # '' if the rig has no z signal
    height_gain_um_per_v: 1.0   # height = 1.0 um/V * AI + 0 um
    height_offset_um: 0.0
    device: Dev1
    grpc_address: ''
/**/trajectory_generator:
  ros__parameters:
    # 64 lines and 8 of flyback at 62.5 Hz: 1000 samples per line at the card's 62.5 kS/s
    # (1008 at the simulator's 63 kS/s), a frame of 72 lines, 1.15 s.
    raster_lines: 64
    raster_pixels_per_line: 64
    raster_line_rate_hz: 62.5
    raster_scan_size_um: 4.0
    raster_fast_shape: smoothed
    raster_slow_shape: staircase
    raster_flyback_lines: 8
/piezo_x/trajectory_generator:
  ros__parameters:
    trajectory: raster_fast
/piezo_y/trajectory_generator:
  ros__parameters:
    trajectory: raster_slow
