"""The five-node graph end to end: a slow triangle comes back as the measured position."""

import numpy as np
from graph_helpers import graph
from piezo_waveform.ros_glue import samples_of

from piezo_msgs.msg import Waveform


def test_slow_triangle_tracks_within_half_a_percent(test_node, tmp_path):
    # Issue 2: linear plant (hysteresis off), quiet sensor, DC-gain feedforward, 1 Hz.
    desired = test_node.collect(Waveform, "desired_position")
    measured = test_node.collect(Waveform, "measured_position")
    overrides = {
        "trajectory_generator": {"frequency_hz": 1.0, "duration_s": 2.0},
        "tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.002},
    }
    with graph(test_node, overrides=overrides, log_dir=tmp_path,
               extra_subscribers={"desired_position": 1, "measured_position": 1}) as procs:
        n_blocks = -(-2 * 63000 // 1024)
        assert test_node.spin_until(lambda: len(measured) >= n_blocks, 60, procs), (len(desired), len(measured))

    # Complete and contiguous, in order, aligned sample for sample with the desired stream.
    firsts = [m.first_sample for m in measured]
    assert firsts == [i * 1024 for i in range(n_blocks)]
    assert [m.first_sample for m in desired] == firsts
    y_d = np.concatenate([samples_of(m) for m in desired])
    y = np.concatenate([samples_of(m) for m in measured])
    steady = slice(63000, 2 * 63000)  # the second period
    rms_percent = 100 * np.sqrt(np.mean((y[steady] - y_d[steady]) ** 2)) / 4.0
    assert rms_percent < 0.5, rms_percent
    # The DC-gain input makes no vibration at 1 Hz: the error is the phase lag plus noise.
    assert np.max(np.abs(y_d[steady])) > 1.99
