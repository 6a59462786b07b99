"""The five-node graph end to end: a slow triangle comes back as the measured position."""

import numpy as np
from graph_helpers import graph
from piezo_waveform.ros_glue import latched_qos, samples_of
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from piezo_msgs.msg import TrackingReport, TrajectoryInfo, Waveform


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


def test_a_run_time_trajectory_change_is_followed_by_the_monitor(test_node, tmp_path):
    """`ros2 param set /piezo/trajectory_generator frequency_hz 25.0`: the monitor's windows follow by themselves."""



    reports = test_node.collect(TrackingReport, "tracking")
    infos = test_node.collect(TrajectoryInfo, "trajectory", qos=latched_qos())
    # Paced by the wall clock (the generator real time, tube_sim as fast as its input comes): an
    # endless batch run would leave any reader slower than the chain (the monitor, on a loaded
    # machine) behind by more than the writers' history, and it would lose blocks.
    overrides = {"trajectory_generator": {"frequency_hz": 10.0, "duration_s": 0.0, "realtime": True},
                 "tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.002, "realtime": False}}
    with graph(test_node, overrides=overrides, log_dir=tmp_path) as procs:
        assert test_node.spin_until(lambda: len(reports) >= 3, 60, procs)
        req = SetParameters.Request(parameters=[Parameter(name="frequency_hz", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=25.0))])
        res = test_node.lifecycle()._call(SetParameters, "/piezo/trajectory_generator/set_parameters", req, 30.0)
        assert res.results[0].successful, res.results[0].reason
        # The generator announces where the new trajectory starts (its lead ahead of the monitor).
        assert test_node.spin_until(lambda: infos and infos[-1].period_samples == 2520, 30, procs)
        change = infos[-1].first_sample + infos[-1].transition_samples
        assert test_node.spin_until(lambda: sum(r.first_sample >= change for r in reports) >= 5, 90, procs)
    before = [r for r in reports if r.samples_compared and r.first_sample + r.samples_compared <= change]
    after = [r for r in reports if r.samples_compared and r.first_sample >= change]
    assert before and after
    assert {(r.samples_compared + r.samples_missing) // r.periods for r in before} == {6300}   # 10 Hz periods
    assert {(r.samples_compared + r.samples_missing) // r.periods for r in after} == {2520}    # 25 Hz periods
    assert all(r.samples_missing == 0 and r.first_sample % 2520 == 0 for r in after)
    assert all(r.rms_error_percent < 3.0 for r in after)
