"""`ros2 param set` on the feedforward while it streams: effective at a block boundary, no step, no NaN."""

import numpy as np
from graph_helpers import graph
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_waveform.ros_glue import samples_of
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from piezo_msgs.msg import Waveform

SLEW_PER_SAMPLE_V = 0.1 / 15e-9 / 63000.0  # amplifier current limit / C_L, per sample, at the piezo


def set_param(test_node, name, value):
    client = test_node.node.create_client(SetParameters, "/piezo/feedforward/set_parameters")
    assert client.wait_for_service(timeout_sec=30)
    if isinstance(value, str):
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=pv)]))
    test_node.spin_until(future.done, 30)
    return future.result().results[0]


G0_UM_PER_V = 0.30071037   # Table 1's DC gain: dc_gain mode outputs y_d / G(0)


def switch_block(u_blocks, desired):
    """Index of the first amplifier_input block that is not y_d / G(0) (None while all are)."""
    y_d = {m.first_sample: samples_of(m) for m in desired}
    return next((m.first_sample // 1024 for m in u_blocks if m.first_sample in y_d
                 and np.max(np.abs(samples_of(m) - y_d[m.first_sample] / G0_UM_PER_V)) > 1e-5), None)


class SwitchWatch:
    """:func:`switch_block` kept up incrementally, so waiting for it costs O(1) per message.

    Re-scanning every block on every spin made this test node slower than the batch graph it
    watches: it fell more than the writers' 1000-block history behind, and blocks were lost to it.
    """

    def __init__(self, u_blocks, desired):
        self.u_blocks, self.desired, self.checked, self.found = u_blocks, desired, 0, None
        self.y_d: dict = {}
        self.indexed = 0

    def __call__(self):
        for m in self.desired[self.indexed:]:
            self.y_d[m.first_sample] = m
        self.indexed = len(self.desired)
        if self.found is None:
            while self.found is None and self.checked < len(self.u_blocks):
                m = self.u_blocks[self.checked]
                if m.first_sample not in self.y_d:
                    break   # its desired block is not here yet
                if np.max(np.abs(samples_of(m) - samples_of(self.y_d[m.first_sample]) / G0_UM_PER_V)) > 1e-5:
                    self.found = m.first_sample // 1024
                self.checked += 1
        return self.found


def steady_peak_offline(overrides: dict, r: float) -> float:
    """Peak |amplifier_input| of the optimal inverse at weight ``r``, steady state, from the same
    cores chained offline (piezo_bringup.offline_chain: equal to the graph sample for sample)."""
    ov = {**overrides, "feedforward": {"input_weight_r": r}}
    u = simulate(node_parameters([default_params_file()], "voltage", "optimal_inverse", ov), 40 * 1024)[
        "amplifier_input"]
    return float(np.max(np.abs(u[10 * 1024:30 * 1024])))


def peak(u_blocks, lo: int, hi: int) -> float:
    return float(max(np.max(np.abs(samples_of(m))) for m in u_blocks[lo:hi]))


def test_mode_and_weight_changes_take_effect_smoothly(test_node, tmp_path):
    u_blocks = test_node.collect(Waveform, "amplifier_input")
    desired = test_node.collect(Waveform, "desired_position")
    drive = test_node.collect(Waveform, "drive")
    overrides = {"trajectory_generator": {"frequency_hz": 75.0, "duration_s": 0.0, "max_blocks_ahead": 64},
                 "tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.0}}
    # What R does, computed offline from the model before the graph starts (this node must not stop
    # taking messages while the batch graph runs): R = 1e-3 trades tracking for input size, the
    # 75 Hz triangle's inverse needs a smaller peak than at R = 0 (7.92 V -> 5.65 V, -29 %).
    peak_r0, peak_r1 = steady_peak_offline(overrides, 0.0), steady_peak_offline(overrides, 1e-3)
    assert peak_r1 < 0.8 * peak_r0, (peak_r0, peak_r1)
    switch_seen = SwitchWatch(u_blocks, desired)
    with graph(test_node, feedforward_mode="dc_gain", overrides=overrides, log_dir=tmp_path,
               extra_subscribers={"amplifier_input": 1, "drive": 1, "desired_position": 1}) as procs:
        assert test_node.spin_until(lambda: len(u_blocks) >= 40, 60, procs)
        refused = set_param(test_node, "mode", "bogus")
        assert not refused.successful and "mode must be one of" in refused.reason
        switched_after = len(u_blocks)
        assert set_param(test_node, "mode", "optimal_inverse").successful
        # R changes only once this node has seen 60 blocks of the new mode, so the window
        # below (30..50 blocks after the switch) is the optimal inverse at R as configured.
        assert test_node.spin_until(lambda: (k := switch_seen()) is not None and len(u_blocks) >= k + 60, 60, procs)
        assert set_param(test_node, "input_weight_r", 1e-3).successful
        n = len(u_blocks)
        # Where it took effect is read from the data: the last 10 blocks' peak below the midpoint ...
        mid = 0.5 * (peak_r0 + peak_r1)
        assert test_node.spin_until(lambda: len(u_blocks) >= n + 10 and peak(u_blocks, -10, None) < mid, 60, procs), \
            (peak_r0, peak_r1, peak(u_blocks, -10, None))
        changed = len(u_blocks)
        # ... then 20 more blocks, the new inverse settled.
        assert test_node.spin_until(lambda: len(u_blocks) >= changed + 40, 60, procs)

    firsts = [m.first_sample for m in u_blocks]
    assert firsts == list(range(0, 1024 * len(firsts), 1024)), "amplifier_input not contiguous through the changes"
    u = np.concatenate([samples_of(m) for m in u_blocks])
    assert np.all(np.isfinite(u))
    # DC gain before, optimal inverse after: the inverse's vibration-cancelling content appears.
    # Where the switch took effect is read from the data (u = y_d / G(0) exactly until then):
    # this node may be many blocks behind the feedforward when it asks for the switch.
    switch = switch_block(u_blocks, desired)   # amplifier_input is contiguous from 0 (above)
    assert switch == switch_seen.found, (switch, switch_seen.found)
    assert switch >= switched_after, (switch, switched_after)   # never before it was asked for
    assert len(u_blocks) >= switch + 50, (len(u_blocks), switch)
    before = u[:1024 * 30]
    after = u[1024 * (switch + 30):1024 * (switch + 50)]
    assert np.max(np.abs(before)) < 2.0 / G0_UM_PER_V * 1.001
    assert np.max(np.abs(np.diff(after))) > 2 * np.max(np.abs(np.diff(before)))
    # The optimal inverse at R = 0 (before the change) and at R = 1e-3 (after it), each at the peak
    # the model predicts to 3 %: the graph runs the weight it was given.
    assert abs(np.max(np.abs(after)) - peak_r0) < 0.03 * peak_r0, (np.max(np.abs(after)), peak_r0)
    assert switch + 50 <= n, (switch, n)   # that window lies before the R change was asked for
    settled = peak(u_blocks, changed + 20, changed + 40)
    assert abs(settled - peak_r1) < 0.03 * peak_r1, (settled, peak_r1, peak_r0)
    # The transitions add no step beyond the amplifier's slew limit (expressed at its input, 20 V/V).
    assert np.max(np.abs(np.diff(u))) < SLEW_PER_SAMPLE_V / 20.0
    d = np.concatenate([samples_of(m) for m in drive])
    assert np.max(np.abs(np.diff(d))) <= SLEW_PER_SAMPLE_V * (1 + 1e-9)
