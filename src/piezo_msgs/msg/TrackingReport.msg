# Tracking statistics of measured_position against desired_position over one window
# of whole trajectory periods, aligned by sample index (never by arrival time).

# stamp: when the report was computed.
std_msgs/Header header

# Index of the first sample of the window on the shared sample clock [samples].
uint64 first_sample

# Samples in the window where both desired and measured were present [samples].
uint64 samples_compared

# Samples in the window missing from either stream (gaps are never bridged) [samples].
uint64 samples_missing

# Whole trajectory periods in the window.
uint32 periods

# Sample rate of the compared streams [Hz].
float64 sample_rate

# Operating range the percentages refer to (4 um for a +-2 um trajectory) [um].
float64 range_um

# RMS and maximum of |measured - desired| [% of range_um].
float64 rms_error_percent
float64 max_error_percent

# The same in length units [um].
float64 rms_error_um
float64 max_error_um

# Output deviation between the rising and falling branches at zero desired
# position, averaged over the window (paper Fig. 4 and 5(b,c)) [% of range_um], [um].
float64 hysteresis_width_percent
float64 hysteresis_width_um
