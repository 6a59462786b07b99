# The trajectory the generator streams on desired_position, published latched (reliable,
# transient local, depth 1) on `trajectory` at start and on every run-time change. The
# tracking monitor windows its statistics on it and the iterative feedforward learns on its
# period, so the frequency is set once, on the generator.

std_msgs/Header header

# triangle, sine, multisine, chirp, file, ramp, staircase, raster_fast or raster_slow.
string kind

# Sample rate of the stream [Hz].
float64 sample_rate

# Fundamental frequency f [Hz]; 0 if aperiodic. period_samples spans
# round(period_samples * f / sample_rate) cycles of it.
float64 frequency_hz

# Period on the sample grid [samples]: the smallest whole-sample repeat (k cycles of f, k = 1
# where sample_rate / f is an integer; a raster_fast axis announces its whole frame); 0 if none.
uint64 period_samples

# The sample where this description takes effect (the stream's start, or the block boundary of
# a change; a cross-fade of transition_samples follows) [samples]. Periods are counted from
# sample 0: period k covers [k P, (k + 1) P).
uint64 first_sample

# Length of the cross-fade from the previous trajectory [samples]; 0 at the start.
uint64 transition_samples

# Peak amplitude about the offset [um], and the offset [um].
float64 amplitude_um
float64 offset_um
