"""The driver's height channel (an AFM's z signal) without ROS: read with the sensors, labelled as they are.

A fake card with one more AI row than axes: the height's volts at tick t are a known function of the first
sensor's reading at the same tick t (loopback: AO[t - 1]), so a height that is one tick off, or labelled
with another block's index, shows at every change of the input.
"""

from __future__ import annotations

import numpy as np
import pytest
from piezo_daq.measured import RAIL_FRACTION, HeightInput
from test_driver_core import B, FakeCard, Harness, settings

HEIGHT_PER_SENSOR = 0.25   # height volts per sensor volt, in the fake wiring
HEIGHT_AT_0V = 0.1         # [V]


class HeightCard(FakeCard):
    """FakeCard (AI[n] = AO[n - 1]) plus a height row: ``0.25 * AI0[n] + 0.1`` V, or ``bad[n]`` where given."""

    def __init__(self, n_axes: int):
        super().__init__(n_axes)
        self.bad: dict[int, float] = {}  # tick -> volts the height channel reads instead

    def read(self, out, n):
        first_tick = self.ai_pos
        k = super().read(out[:self.n], n)
        out[self.n, :k] = HEIGHT_PER_SENSOR * out[0, :k] + HEIGHT_AT_0V
        for t in range(first_tick, first_tick + k):
            if t in self.bad:
                out[self.n, t - first_tick] = self.bad[t]
        return k


def height_harness(**kw):
    s = settings(height_channel="ai2", height_gain_um_per_v=2.0, height_offset_um=-0.5, **kw)
    heights: list = []
    h = Harness(s, card=HeightCard(s.n_axes), start=False)
    h.core.emit_height = lambda first, x: heights.append((first, x.copy()))
    h.core.start(h.card)
    return h, heights


def volts_to_um(v):
    return 2.0 * np.asarray(v) - 0.5


def test_settings_add_one_ai_channel_for_the_height_and_check_it():
    s = settings(axes=["/x", "/y"], ao_channel="ao0:1", ai_channel="ai0:1", height_channel="Dev1/ai5")
    assert (s.has_height, s.n_ai, s.height_channel, s.height_topic) == (True, 3, "Dev1/ai5", "/piezo_z/topography")
    assert (settings().has_height, settings().n_ai) == (False, 1)
    for change, reason in ((dict(height_channel="ai0"), "is also in ai_channel"),
                           (dict(height_channel="ai2:3"), "names 2 channels"),
                           (dict(height_channel="ai2", height_gain_um_per_v=0.0), "height_gain_um_per_v must not"),
                           (dict(height_channel="ai2", height_topic="/piezo z/topo"), "is not a topic name")):
        with pytest.raises(ValueError, match=reason):
            settings(**change)


def test_the_height_is_read_at_the_ticks_of_the_measured_position_and_carries_its_indices():
    h, heights = height_harness()
    x = np.concatenate([np.sin(2 * np.pi * (k * B + np.arange(B)) / 700.0) for k in range(10)])
    for k in range(10):
        h.feed(0, k * B, x[k * B:(k + 1) * B])
    assert h.wait(lambda: len(h.blocks[0]) == 10 and len(heights) >= 10)
    assert h.core.stop()
    got = dict(heights)
    assert sorted(got)[:10] == [k * B for k in range(10)]
    for k in range(10):
        measured_v = h.measured()[k * B]  # sensor gain 1, offset 0: the AI volts of the same ticks
        want = volts_to_um(HEIGHT_PER_SENSOR * measured_v + HEIGHT_AT_0V)
        np.testing.assert_array_equal(got[k * B], want)
    # the ramp to zero is read too: height blocks go on past the input, each a block written
    assert max(got) >= 10 * B and all(len(v) == B for v in got.values())
    assert h.core.snapshot()["height_blocks"] == len(heights)


def test_the_height_goes_on_where_an_axis_holds_and_both_axes_keep_their_indices():
    h, heights = height_harness(axes=["/x", "/y"], ao_channel="ao0:1", ai_channel="ai0:1")
    for k in range(10):
        h.feed(0, k * B, np.full(B, 0.5 + 0.1 * k))
        if k != 6:  # y misses block 6: its output holds, nothing is measured for y there
            h.feed(1, k * B, np.full(B, -1.0))
    assert h.wait(lambda: len(h.blocks[0]) == 10 and len(h.blocks[1]) == 9 and len(heights) >= 10)
    assert h.core.stop()
    got = dict(heights)
    assert 6 * B not in h.measured(1) and 6 * B in got  # the tip still reads the sample while y holds
    for k in range(10):
        np.testing.assert_array_equal(got[k * B], volts_to_um(HEIGHT_PER_SENSOR * h.measured(0)[k * B]
                                                              + HEIGHT_AT_0V))


def test_a_non_finite_or_railed_height_is_held_or_limited_and_reported_with_its_count():
    h, heights = height_harness()
    h.card.bad = {100: np.nan, 101: np.inf, 2 * B + 5: 10.0, 2 * B + 6: -10.0, 2 * B + 7: 1e300}
    for k in range(6):
        h.feed(0, k * B, np.full(B, 2.0))
    assert h.wait(lambda: len(heights) >= 6)
    assert h.core.stop()
    z = np.concatenate([x for _, x in sorted(heights)])
    assert np.all(np.isfinite(z))
    assert z[100] == z[101] == z[99]  # held at the last finite reading
    assert list(z[2 * B + 5:2 * B + 8]) == list(volts_to_um([10.0, -10.0, 10.0]))  # limited to the range
    events = {(e[0], e[3]) for e in h.events}
    assert ("height_nonfinite", 2) in events and ("height_out_of_range", 3) in events
    assert not any(e[0].startswith("height") and e[3] not in (2, 3) for e in h.events)


def test_height_input_counts_the_rail_of_a_16_bit_converter_and_nothing_inside():
    hi = HeightInput(gain_um_per_v=0.5, offset_um=1.0, range_v=10.0)
    lsb = 20.0 / 65536
    um, bad, over = hi.convert(np.array([10.0 - lsb, -10.0, 10.0 - 2 * lsb, -10.0 + lsb, 0.0, np.nan]))
    assert (bad, over) == (1, 2) and hi.last_finite_v == 0.0
    np.testing.assert_array_equal(um, 0.5 * np.array([10.0 - lsb, -10.0, 10.0 - 2 * lsb, -10.0 + lsb, 0.0, 0.0])
                                  + 1.0)
    assert 10.0 * RAIL_FRACTION == 10.0 - lsb


def test_the_two_axis_raster_config_reads_the_height_on_ai2_and_publishes_it_where_probe_sim_does():
    from pathlib import Path

    from piezo_daq.parameters import driver_settings
    from piezo_model.parameters import resolve

    config = Path(__file__).resolve().parents[1] / "config" / "raster_two_axes.yaml"
    s = driver_settings(resolve("daq_driver", "/piezo", [config]))
    assert (s.axes, s.ai_channels, s.height_channel) == (("/piezo_x", "/piezo_y"), ("Dev1/ai0", "Dev1/ai1"), "Dev1/ai2")
    assert (s.n_ai, s.height_topic, s.height_gain_um_per_v, s.height_offset_um) == (3, "/piezo_z/topography", 1.0, 0.0)
