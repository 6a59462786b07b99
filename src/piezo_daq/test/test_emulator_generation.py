"""Finite and regenerating generation on the emulator through the real nidaqmx 1.7 client.

WaitUntilTaskDone, IsTaskDone, regeneration (DAQmx's default) for finite and continuous AO, a restart
without a new write, a write to a running regenerating task, waveform writes and reads (nitypes'
AnalogWaveform). AI on the AO sample clock and start trigger reads back what was generated (the
loopback: AI i = AO i one sample later).

Every wait is for a condition with a generous deadline; the assertions are on values, counts and order.
"""

from __future__ import annotations

import datetime
import time

import nidaqmx
import numpy as np
import pytest
from grpc_client_helpers import LSB, tasks
from nidaqmx.constants import AcquisitionType, WaveformAttributeMode
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError
from nitypes.waveform import AnalogWaveform

DEADLINE_S = 30.0


def posix_s(stamp) -> float:
    """POSIX seconds of a waveform's timestamp (an nitypes DateTime, UTC), to the microsecond."""
    return datetime.datetime(stamp.year, stamp.month, stamp.day, stamp.hour, stamp.minute, stamp.second,
                             stamp.microsecond, tzinfo=datetime.UTC).timestamp()


def on_ao_clock(ai: nidaqmx.Task, rate: float, mode: AcquisitionType, n: int) -> None:
    ai.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-10, max_val=10)
    ai.timing.cfg_samp_clk_timing(rate, source="/Dev1/ao/SampleClock", sample_mode=mode, samps_per_chan=n)
    ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ao/StartTrigger")


def test_finite_regenerated_generation_and_a_restart_without_a_new_write(emu, channel):
    n_written, n_total, rate = 1000, 2500, 20_000.0
    pattern = ((np.arange(n_written) * 37) % 2001 - 1000) * 4 * LSB  # on the converters' grid: exact round trip
    runs = []
    with tasks(channel, "ao", "ai") as (ao, ai):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.FINITE, samps_per_chan=n_total)
        on_ao_clock(ai, rate, AcquisitionType.FINITE, n_total)
        assert ao.write(pattern, auto_start=False) == n_written  # regeneration allowed: DAQmx's default
        for _ in range(2):  # the second run has no write of its own: the card regenerates its buffer again
            ai.start()
            ao.start()
            ao.wait_until_done(timeout=DEADLINE_S)
            assert ao.is_task_done()
            runs.append(np.asarray(ai.read(number_of_samples_per_channel=n_total, timeout=DEADLINE_S)))
            ai.wait_until_done(timeout=DEADLINE_S)
            assert ai.is_task_done()
            assert emu.state()["generated"] == n_total
            ao.stop()
            ai.stop()
    generated = np.tile(pattern, 3)[:n_total]
    first, second = runs
    assert first.shape == second.shape == (n_total,)
    np.testing.assert_array_equal(first[1:], generated[:-1])  # AI sample n sees AO sample n - 1
    np.testing.assert_array_equal(second[1:], generated[:-1])
    assert first[0] == 0.0  # before the first run the output held 0 V ...
    assert second[0] == generated[-1]  # ... before the second, the last sample of the first


def test_continuous_regeneration_is_never_done(emu, channel):
    with tasks(channel, "ao") as (ao,):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(10_000.0, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=1000)
        ao.write(np.full(1000, 0.5), auto_start=False)
        ao.start()
        assert not ao.is_task_done()
        with pytest.raises(DaqError) as ei:
            ao.wait_until_done(timeout=0.2)
        assert ei.value.error_code == DAQmxErrors.WAIT_UNTIL_DONE_DOES_NOT_INDICATE_DONE
        assert not ao.is_task_done()  # the timeout did not stop it
        ao.stop()


def test_write_to_a_running_regenerating_task_replaces_the_buffer(emu, channel):
    n_buf, rate = 1000, 10_000.0
    old_v, new_v = 3200 * LSB, 6400 * LSB  # on the converters' grid: read back exactly
    ai_values = []
    with tasks(channel, "ao", "ai") as (ao, ai):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=n_buf)
        on_ao_clock(ai, rate, AcquisitionType.CONTINUOUS, 200_000)
        ao.write(np.full(n_buf, old_v), auto_start=False)
        ai.start()
        ao.start()
        ai_values.extend(ai.read(number_of_samples_per_channel=500, timeout=DEADLINE_S))
        # waits until the samples it replaces have been generated once, then replaces all of them
        assert ao.write(np.full(n_buf, new_v), timeout=DEADLINE_S) == n_buf
        end = time.monotonic() + DEADLINE_S
        while ai_values.count(new_v) < 2 * n_buf:  # two whole passes of the new buffer
            assert time.monotonic() < end, "timed out waiting for the new buffer's samples"
            ai_values.extend(ai.read(number_of_samples_per_channel=n_buf, timeout=DEADLINE_S))
        assert ao.out_stream.total_samp_per_chan_generated >= len(ai_values)
        ao.stop()
        ai.stop()
    values = np.asarray(ai_values)
    assert set(np.unique(values)) == {0.0, old_v, new_v}
    assert values[0] == 0.0 and np.all(values[1:500] == old_v)
    switch = int(np.argmax(values == new_v))
    assert switch >= 500 and np.all(values[1:switch] == old_v) and np.all(values[switch:] == new_v)


def test_waveform_write_and_reads_with_timing_and_channel_names(emu, channel):
    n_written, n_total, rate = 1000, 1500, 63_000.0  # 63 kS/s: the card makes 100 MHz / 1587
    k = np.arange(n_written)
    patterns = [((k * 37) % 2001 - 1000) * 4 * LSB, ((k * 11) % 1001 - 500) * -8 * LSB]
    with tasks(channel, "ao", "ai") as (ao, ai):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0:1", min_val=-10, max_val=10)
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.FINITE, samps_per_chan=n_total)
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0:1", min_val=-10, max_val=10)
        ai.timing.cfg_samp_clk_timing(rate, source="/Dev1/ao/SampleClock", sample_mode=AcquisitionType.FINITE,
                                      samps_per_chan=n_total)
        ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ao/StartTrigger")
        assert ao.write([AnalogWaveform.from_array_1d(p) for p in patterns], auto_start=False) == n_written
        card_rate = ao.timing.samp_clk_rate
        host_before = time.time()
        ai.start()
        ao.start()
        first = ai.read_waveform(400, timeout=DEADLINE_S)
        host_after_first = time.time()
        second = ai.read_waveform(600, timeout=DEADLINE_S)
        ai.in_stream.waveform_attribute_mode = WaveformAttributeMode.NONE
        third = ai.read_waveform(500, timeout=DEADLINE_S)
        ao.wait_until_done(timeout=DEADLINE_S)
        ao.stop()
        ai.stop()
    assert card_rate == pytest.approx(100e6 / 1587, rel=1e-12)
    for ch, p in enumerate(patterns):
        got = np.concatenate([first[ch].scaled_data, second[ch].scaled_data, third[ch].scaled_data])
        np.testing.assert_array_equal(got[1:], np.tile(p, 2)[:n_total - 1])  # AI n = AO n - 1
    for waveforms, n in ((first, 400), (second, 600)):
        assert [w.sample_count for w in waveforms] == [n, n]
        assert [w.channel_name for w in waveforms] == ["Dev1/ai0", "Dev1/ai1"]
        assert [w.extended_properties["NI_UnitDescription"] for w in waveforms] == ["Volts", "Volts"]
        assert [w.timing.sample_interval.total_seconds() for w in waveforms] == pytest.approx([1 / card_rate] * 2,
                                                                                             rel=1e-9)
    # t0 is the host time of the first sample read: after the start, its block's last sample before the read returned
    t0_first = posix_s(first[0].timing.start_time)
    assert host_before <= t0_first and t0_first + 399 / card_rate <= host_after_first + 1e-3
    step = second[0].timing.start_time - first[0].timing.start_time  # 400 samples of the card's clock
    assert step.total_seconds() == pytest.approx(400 / card_rate, abs=1e-9)
    assert first[1].timing.start_time == first[0].timing.start_time
    assert [w.sample_count for w in third] == [500, 500]
    assert [dict(w.extended_properties) for w in third] == [{}, {}]
