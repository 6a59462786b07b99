"""Shared defaults of the rig: one place for the numbers every package agrees on.

63 kS/s is the least common multiple of the paper's Table 3 frequencies (10, 25, ..., 250 Hz),
so every trajectory period is a whole number of samples; it gives 21 samples per cycle of the
3.05 kHz mode and 13 of the 4.88 kHz amplifier pole, and puts Nyquist (31.5 kHz) above every
pole and zero of Tables 1-2. A 1024-sample block is 16.3 ms: 61 blocks/s, few enough that
per-message overhead is a small share of a core. The paper's trajectory is a +-2 um filtered
triangle (Sec. 3.1), so the operating range the errors refer to is 4 um.
"""

SAMPLE_RATE_HZ = 63000.0
BLOCK_SIZE = 1024
AMPLITUDE_UM = 2.0
RANGE_UM = 2 * AMPLITUDE_UM
TRIANGLE_HARMONICS = 3

__all__ = ["AMPLITUDE_UM", "BLOCK_SIZE", "RANGE_UM", "SAMPLE_RATE_HZ", "TRIANGLE_HARMONICS"]
