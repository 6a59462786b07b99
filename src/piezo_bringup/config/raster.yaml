# A two-axis raster scan (issue 22): x plays the raster's fast axis, y its slow axis, one
# namespace each, on the shared sample clock. Give it after params.yaml to the graph of each
# namespace (piezo-launch --namespace /piezo_x ... --params-file raster.yaml, and the same with
# /piezo_y); with the DAQ driver's two axes see piezo_daq's config/raster_two_axes.yaml.
#
# Both generators read the same raster_* values, and each sample is a function of its index
# alone, so x[n] and y[n] are the two axes of one RasterScan at every sample n both put out; the
# same start_sample (0, the default) gives both streams the same blocks. Each announces the
# frame as its period: (128 + 8 flyback) lines x 840 samples = 114,240 samples, 1.81 s, the
# grid on which the tracking monitor windows and the iterative feedforward learns.
/**/trajectory_generator:
  ros__parameters:
    raster_lines: 128
    raster_pixels_per_line: 128
    # 75 Hz: 840 samples per line at 63 kS/s (a multiple of 4, as the smoothed triangle needs).
    # At the DAQ's 62.5 kS/s it is 833.3 samples and refused: use 62.5 Hz (1000 samples) there.
    raster_line_rate_hz: 75.0
    # +-2 um on both axes, centred.
    raster_scan_size_um: 4.0
    raster_offset_um: 0.0
    # The paper's triangle filtered to its first 3 odd harmonics (`harmonics`): no corners to
    # ring the 212 Hz mode. One level per line in y, raised-cosine steps over 5 % of a line.
    raster_fast_shape: smoothed
    harmonics: 3
    raster_slow_shape: staircase
    raster_step_fraction: 0.05
    raster_flyback_lines: 8
/piezo_x/trajectory_generator:
  ros__parameters:
    trajectory: raster_fast
/piezo_y/trajectory_generator:
  ros__parameters:
    trajectory: raster_slow
