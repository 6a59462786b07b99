"""Digital I/O on the emulated PCIe-6361 through the real nidaqmx client.

The patterns of NI's ``digital_in``/``digital_out`` examples and of
``synchronization/multi_function/cont_ai_di_acq.py``: DO lines read back by a DI task (a card reads
the levels on its own driven pins), whole ports and single lines, the integer and line reads, DI
clocked by the AI sample clock, and the card's errors for static ports and lines it does not have.
"""

from __future__ import annotations

import numpy as np
import pytest
from grpc_client_helpers import tasks
from nidaqmx.constants import AcquisitionType, LineGrouping
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError
from nidaqmx.stream_readers import DigitalSingleChannelReader
from nidaqmx.stream_writers import DigitalSingleChannelWriter
from nitypes.waveform import DigitalWaveform
from piezo_daq.emulator.control_service import control

ALL = LineGrouping.CHAN_FOR_ALL_LINES
PER_LINE = LineGrouping.CHAN_PER_LINE


def test_do_written_then_di_read_on_the_same_lines_returns_the_pattern(emu, channel):
    """0xA5 on port0/line0:7 reads back as the word, as 8 single lines and as U8/U16 reads; unwritten lines read 0."""
    with tasks(channel, "do", "di_word", "di_lines") as (do, di_word, di_lines):
        do.do_channels.add_do_chan("Dev1/port0/line0:7", line_grouping=ALL)
        assert do.write(0xA5) == 1
        di_word.di_channels.add_di_chan("Dev1/port0", line_grouping=ALL)  # all 32 lines: 24 not driven
        assert di_word.read() == 0xA5
        assert di_word.di_channels[0].di_num_lines == 32
        di_lines.di_channels.add_di_chan("Dev1/port0/line0:7", line_grouping=PER_LINE)
        assert di_lines.read() == [True, False, True, False, False, True, False, True]
        assert [c.physical_channel.name for c in di_lines.di_channels][:2] == ["Dev1/port0/line0", "Dev1/port0/line1"]
        reader = DigitalSingleChannelReader(di_word.in_stream)
        assert reader.read_one_sample_port_byte() == 0xA5  # ReadDigitalU8
        many = np.zeros(3, dtype=np.uint16)
        assert reader.read_many_sample_port_uint16(many, number_of_samples_per_channel=3) == 3  # ReadDigitalU16
        assert many.tolist() == [0xA5] * 3
        DigitalSingleChannelWriter(do.out_stream).write_one_sample_port_uint32(0x3C)  # WriteDigitalU32
        assert di_word.read() == 0x3C


def test_an_undriven_line_reads_the_level_the_control_service_gives_it(emu, channel):
    with tasks(channel, "do", "di") as (do, di):
        di.di_channels.add_di_chan("Dev1/port1/line0:3", line_grouping=ALL)
        assert di.read() == 0  # pull-down: nothing wired reads low
        control(emu.address, "set_di_lines", levels={"port1/line1": True, "port1/line3": True})
        assert di.read() == 0b1010
        do.do_channels.add_do_chan("Dev1/port1/line3", line_grouping=PER_LINE)
        do.write(False)  # a driven line reads its own output, not the outside level
        assert di.read() == 0b0010


def test_di_on_the_ai_sample_clock_takes_one_sample_per_ai_sample_at_the_same_index(emu, channel):
    """As cont_ai_di_acq: DI started first on /Dev1/ai/SampleClock, then AI. With the clock frozen after K AI
    samples, DI has acquired exactly K too. A line raised then reads low up to DI sample K and high from K + 1 on:
    sample K's tick (AI's too) came before the change, only its count waits for the next tick (the emulator
    counts sample j once tick j + 1 has come, as AI's samples are counted)."""
    rate = 1000.0
    with tasks(channel, "ai", "di") as (ai, di):
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS)
        di.di_channels.add_di_chan("Dev1/port0", line_grouping=ALL)
        di.timing.cfg_samp_clk_timing(rate, "/Dev1/ai/SampleClock", sample_mode=AcquisitionType.CONTINUOUS)
        di.start()
        assert di.in_stream.total_samp_per_chan_acquired == 0  # waits for the AI clock
        ai.start()
        assert len(ai.read(number_of_samples_per_channel=150)) == 150
        control(emu.address, "freeze_clock")
        k = ai.in_stream.total_samp_per_chan_acquired
        assert k >= 150
        assert di.in_stream.total_samp_per_chan_acquired == k
        control(emu.address, "set_di_lines", levels={"port0/line0": True})
        control(emu.address, "resume_clock")
        ai_data = ai.read(number_of_samples_per_channel=k + 200 - 150)
        di_data = di.read(number_of_samples_per_channel=k + 200)
        assert len(ai_data) == k + 50 and len(di_data) == k + 200
        assert di_data[:k + 1] == [0] * (k + 1)
        assert di_data[k + 1:] == [1] * 199
        ai.stop()
        di.stop()


def test_finite_di_on_its_own_clock_acquires_its_samples_per_channel_and_is_done(emu, channel):
    with tasks(channel, "di") as (di,):
        di.di_channels.add_di_chan("Dev1/port0/line0:3", line_grouping=PER_LINE)
        di.timing.cfg_samp_clk_timing(10_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=50)
        data = di.read(number_of_samples_per_channel=-1)  # READ_ALL_AVAILABLE: all 50 of a finite task
        assert [len(row) for row in data] == [50] * 4
        assert di.is_task_done()
        assert di.in_stream.total_samp_per_chan_acquired == 50


@pytest.mark.parametrize("port", ["port1", "port2"])
def test_a_static_port_refuses_a_sample_clock_with_the_cards_error(emu, channel, port):
    with tasks(channel, "di") as (di,):
        di.di_channels.add_di_chan(f"Dev1/{port}/line0:7", line_grouping=ALL)
        di.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        with pytest.raises(DaqError) as err:
            di.start()
        assert err.value.error_code == DAQmxErrors.INVALID_ATTRIBUTE_VALUE.value  # -200077
        assert "SampTimingType" in str(err.value) and port in str(err.value)


@pytest.mark.parametrize("lines", ["Dev1/port3", "Dev1/port0/line32", "Dev1/port1/line8", "Dev1/ai0"])
@pytest.mark.parametrize("kind", ["di", "do"])
def test_lines_the_card_lacks_get_the_cards_error(emu, channel, lines, kind):
    with tasks(channel, "t") as (t,):
        add = t.di_channels.add_di_chan if kind == "di" else t.do_channels.add_do_chan
        with pytest.raises(DaqError) as err:
            add(lines, line_grouping=ALL)
        assert err.value.error_code == DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST.value  # -200170


def test_device_discovery_lists_the_cards_lines_and_ports(emu, channel):
    import nidaqmx.system
    from grpc_client_helpers import opts

    dev = nidaqmx.system.System(grpc_options=opts(channel)).devices["Dev1"]
    assert [p.name for p in dev.di_ports] == ["Dev1/port0", "Dev1/port1", "Dev1/port2"]
    assert len(dev.di_lines) == 48 and len(dev.do_lines) == 48
    assert dev.di_lines[31].name == "Dev1/port0/line31" and dev.do_lines[-1].name == "Dev1/port2/line7"


@pytest.mark.parametrize("as_waveform", [False, True])
def test_do_and_di_on_the_ai_sample_clock_di_sample_k_reads_do_sample_k(emu, channel, as_waveform):
    """Correlated DIO: DO regenerating a 7-sample pattern and DI, both clocked by AI; DI[k] == DO[k mod 7].

    The pattern written as port words (WriteDigitalU32) or as an nitypes DigitalWaveform (WriteDigitalWaveforms,
    signal i = line i)."""
    pattern = [0x1, 0x6, 0x0, 0xF, 0x8, 0x3, 0x5]
    with tasks(channel, "ai", "do", "di") as (ai, do, di):
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(2000.0, sample_mode=AcquisitionType.CONTINUOUS)
        do.do_channels.add_do_chan("Dev1/port0/line0:3", line_grouping=ALL)
        do.timing.cfg_samp_clk_timing(2000.0, "/Dev1/ai/SampleClock", sample_mode=AcquisitionType.CONTINUOUS,
                                      samps_per_chan=len(pattern))
        data = DigitalWaveform.from_port(pattern, mask=0xF) if as_waveform else pattern
        assert do.write(data) == len(pattern)
        di.di_channels.add_di_chan("Dev1/port0/line0:7", line_grouping=ALL)
        di.timing.cfg_samp_clk_timing(2000.0, "/Dev1/ai/SampleClock", sample_mode=AcquisitionType.CONTINUOUS)
        do.start()
        di.start()
        ai.start()
        data = di.read(number_of_samples_per_channel=300)
        assert data == [pattern[k % len(pattern)] for k in range(300)]


def test_finite_do_on_its_own_clock_is_done_after_its_samples_and_holds_the_last(emu, channel):
    with tasks(channel, "do", "di") as (do, di):
        do.do_channels.add_do_chan("Dev1/port0/line5", line_grouping=PER_LINE)
        do.timing.cfg_samp_clk_timing(10_000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=300)
        assert do.write([bool(k % 2) for k in range(100)]) == 100  # regenerated: sample 299 is buffer[99], high
        do.start()
        do.wait_until_done(timeout=5.0)
        assert do.out_stream.total_samp_per_chan_generated == 300
        di.di_channels.add_di_chan("Dev1/port0/line5", line_grouping=PER_LINE)
        assert di.read() is True
        do.stop()
        assert di.read() is True


def test_a_di_start_trigger_is_refused_not_ignored(emu, channel):
    with tasks(channel, "di") as (di,):
        di.di_channels.add_di_chan("Dev1/port0/line0", line_grouping=PER_LINE)
        di.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.CONTINUOUS)
        assert di.timing.samp_clk_max_rate == 10e6
        di.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/PFI0")
        with pytest.raises(DaqError) as err:
            di.start()
        assert err.value.error_code == DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT.value
        assert "triggers of DI/DO tasks are not emulated" in str(err.value)
