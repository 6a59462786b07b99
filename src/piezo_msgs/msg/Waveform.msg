# One block of a uniformly sampled signal on the graph's shared sample clock.
# Blocks of one stream are contiguous: the next block's first_sample is this
# block's first_sample plus len(samples).

# stamp: time of the first sample (wall clock of the producer); frame_id: the axis.
std_msgs/Header header

# Index of samples[0] on the shared sample clock [samples].
uint64 first_sample

# Sample rate [Hz].
float64 sample_rate

# What the samples are: "position", "voltage", "charge" or "height" (a probe's z signal: topography).
string quantity

# Unit of the samples: "um" (position, height), "V" (voltage), "C" (charge).
string unit

# The samples, in `unit`.
float64[] samples
