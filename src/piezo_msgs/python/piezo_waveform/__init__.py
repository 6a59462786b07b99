"""Streaming-signal contract of ``piezo_msgs/Waveform``, shared by every node and by any DAQ driver.

Pure Python (numpy, no rclpy) except the thin rclpy side, imported through
:mod:`piezo_waveform.ros_glue` (``ros_topics``, ``ros_parameters``, ``ros_diagnostics``,
``ros_lifecycle``, ``ros_main``):

- :mod:`~piezo_waveform.sequencer`: contiguity by ``first_sample`` and metadata checks;
- :mod:`~piezo_waveform.intake`: accepting a block (check, report, hold NaN, clamp);
- :mod:`~piezo_waveform.hold`: hold the last finite value;
- :mod:`~piezo_waveform.fades`: the one raised-cosine cross-fade;
- :mod:`~piezo_waveform.filters`: stateful block filtering (a stream of blocks gives the one-shot
  result bit for bit); import it from its module: it needs scipy.signal, which costs a node that does
  not filter (the generator, the monitor, the recorder) most of a second at start-up;
- :mod:`~piezo_waveform.matched`: hold a producer's first blocks until its readers are matched.
"""

from piezo_waveform.fades import crossfade, fade_weight
from piezo_waveform.hold import hold_last_finite
from piezo_waveform.intake import ERROR, OK, WARN, Accepted, BlockIntake
from piezo_waveform.sequencer import MAX_SAMPLE_INDEX, BlockSequencer, BlockVerdict

__all__ = ["ERROR", "MAX_SAMPLE_INDEX", "OK", "WARN", "Accepted", "BlockIntake", "BlockSequencer",
           "BlockVerdict",
           "crossfade", "fade_weight", "hold_last_finite"]
