"""Whatever junk comes first, the monitor resynchronises and reports the valid stream right."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_bringup.monitor import MonitorCore
from piezo_model.parameters import defaults

FS = 63000.0
B = 1024
PERIOD = 2520

junk_block = st.tuples(
    st.sampled_from(["desired", "measured"]),
    st.one_of(st.integers(0, 10**6), st.integers(2**62, 2**62 + 10**6), st.integers(2**63 - 5000, 2**64 + 10),
              st.integers(-10, -1)),
    st.integers(0, 3000),
    st.sampled_from([0.0, 1.0, 1e300, float("nan")]),
)


@settings(max_examples=25, deadline=None)
@given(st.lists(junk_block, max_size=12))
def test_reports_after_junk_have_nothing_missing(junk):
    core = MonitorCore({**defaults("tracking_monitor"), "discard_periods": 0})
    core.set_trajectory(PERIOD, 0, 0, FS)
    for stream, first, n, value in junk:
        core.add(stream, first, np.full(n, value), FS)
    start = 3 * 2**61 // PERIOD * PERIOD   # 2^61 from any junk index: a gap or a restart
    reports = []
    for k in range(120):
        first = start + k * B
        y = 2.0 * np.sin(2 * np.pi * np.arange(first, first + B) / PERIOD)
        reports += core.add("desired", first, y, FS)
        reports += core.add("measured", first, y + 0.01, FS)
    late = [r for r in reports if r.first_sample >= start + 20 * B]
    assert len(late) >= 5
    for r in late:
        assert r.samples_missing == 0 and r.samples_compared > 0
        assert abs(r.rms_error_um - 0.01) < 1e-9
