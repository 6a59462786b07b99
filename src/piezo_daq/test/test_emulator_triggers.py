"""Start triggers and the onboard FIFO on the emulator through the real nidaqmx 1.7 client.

The patterns of NI's examples: AI and AO started on the same tick by one's start trigger
(``synchronization/multi_function/ai_ao_sync.py`` and the reverse), a task waiting for a PFI edge
(``analog_in/cont_voltage_acq_int_clk_dig_start.py``), and non-regenerating AO fed one block at a time
(``analog_out/cont_gen_voltage_wfm_int_clk_non_regen.py``), which the card's onboard FIFO sustains.
The loopback behind the card: AI i at tick n is AO i at tick n - 1 (AI sample 0 reads the held 0 V).
"""

from __future__ import annotations

import time

import grpc
import numpy as np
import pytest
from grpc_client_helpers import LSB, tasks
from nidaqmx.constants import AcquisitionType, RegenerationMode
from nidaqmx.errors import DaqError
from piezo_daq.emulator import DaqmxEmulator, pcie_6361
from piezo_daq.emulator.control_service import control

FIFO = 8191  # the PCIe-6361's AO onboard FIFO, samples per channel


def pattern(n: int) -> np.ndarray:
    """``n`` distinct volts on the DAC's grid (a ramp of whole codes), so a sample's index shows in its value."""
    return (np.arange(n) - n // 2) * 7 * LSB


def wait_for(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.005)


def model_task(emu: DaqmxEmulator, name: str):
    return emu.model.task(name)


@pytest.mark.parametrize("triggered", ["ai_by_ao", "ao_by_ai"])
def test_ai_and_ao_on_their_own_clocks_start_on_the_same_tick_through_a_start_trigger(emu, channel, triggered):
    """AI on its own clock, started by /Dev1/ao/StartTrigger (or AO started by /Dev1/ai/StartTrigger, as
    ai_ao_sync does): AI sample k is taken at AO tick k, so AI[k] is AO[k - 1] for every k."""
    rate, n = 10_000.0, 2000
    wave = pattern(n)
    with tasks(channel, "ai", "ao") as (ai, ao):
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-10, max_val=10)
        ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=20_000)
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=n)
        ao.write(wave)
        if triggered == "ai_by_ao":
            ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ao/StartTrigger")
            ai.start()  # armed
            first = ao
        else:
            ao.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/ai/StartTrigger")
            ao.start()  # armed
            first = ai
        assert emu.state()["generated"] == 0 and ai.in_stream.avail_samp_per_chan == 0
        first.start()  # its start trigger starts the other one
        got = np.array(ai.read(number_of_samples_per_channel=3 * n, timeout=5.0))
        assert model_task(emu, "ai").first_tick == 0  # AI sample 0 is AO tick 0
    expected = np.concatenate([[0.0], np.tile(wave, 3)[:3 * n - 1]])  # regenerated: AO tick j is wave[j % n]
    assert np.max(np.abs(got - expected)) <= 1e-12


def test_a_pfi_triggered_ai_takes_no_sample_before_the_edge_and_its_first_at_the_edge(emu, channel):
    """AI on the AO sample clock, started by a rising edge on PFI0 (fired through the control service): no
    sample while 2000 AO ticks pass and a falling edge comes, then AI sample 0 is the tick of the edge."""
    rate, n = 10_000.0, 1000
    wave = pattern(n)
    with tasks(channel, "ao", "ai") as (ao, ai):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=n)
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-10, max_val=10)
        ai.timing.cfg_samp_clk_timing(rate, source="/Dev1/ao/SampleClock", sample_mode=AcquisitionType.CONTINUOUS,
                                      samps_per_chan=20_000)
        ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/PFI0")  # rising, DAQmx's default
        ao.write(wave)
        ao.start()
        ai.start()
        wait_for(lambda: emu.state()["generated"] >= 2 * n)
        assert control(emu.address, "fire_pfi", line="PFI0", edge="falling") == 0
        assert ai.in_stream.avail_samp_per_chan == 0
        emu.freeze_clock()
        edge_tick = emu.state()["generated"]
        assert control(emu.address, "fire_pfi", line="/Dev1/PFI0", edge="rising") == 1
        assert ai.in_stream.avail_samp_per_chan == 0  # the clock is stopped: nothing since the edge yet
        emu.resume_clock()
        got = np.array(ai.read(number_of_samples_per_channel=500, timeout=5.0))
    assert edge_tick >= 2 * n
    expected = wave[(edge_tick - 1 + np.arange(500)) % n]  # AI at tick edge_tick + i reads AO tick edge_tick + i - 1
    assert np.max(np.abs(got - expected)) <= 1e-12


def test_a_periodic_pfi_edge_starts_own_clock_ai_on_the_edge_and_without_an_edge_a_read_times_out():
    """A square wave of 0.3 s on PFI0: AI armed on it starts on the next rising edge (sample count at a frozen
    time = whole periods since that edge); AI armed on PFI1, where nothing is wired, gets -200284 and no sample."""
    rate, period = 1000.0, 0.3
    with DaqmxEmulator([pcie_6361()], pfi_periods={"Dev1/PFI0": period}) as emu:
        ch = grpc.insecure_channel(emu.address)
        with tasks(ch, "ai") as (ai,):
            ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
            ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=10_000)
            ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/PFI0")
            ai.start()
            armed_at = model_task(emu, "ai").start_dev
            edge = (np.floor(armed_at / period) + 1) * period
            assert model_task(emu, "ai").trig_at == pytest.approx(edge, abs=1e-12)
            wait_for(lambda: emu.state()["device_time_s"] > edge + 0.05)
            emu.freeze_clock()
            frozen = emu.state()["device_time_s"]
            assert ai.in_stream.avail_samp_per_chan == int(np.floor((frozen - edge) * rate + 1e-9))
            assert model_task(emu, "ai").own_t0 == pytest.approx(edge, abs=1e-12)
            emu.resume_clock()
            ai.stop()
            ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/PFI1")
            ai.start()
            with pytest.raises(DaqError) as err:
                ai.read(number_of_samples_per_channel=10, timeout=0.3)
            assert err.value.error_code == -200284 and err.value.samps_per_chan_read == 0
        ch.close()


def test_non_regenerating_ao_written_a_block_at_a_time_is_sustained_by_the_fifo_and_underflows_when_it_drains():
    """The non_regen example's pattern (buffer = one 1000-sample block, a write per block, each waiting for
    room): no underflow, the writes lead by more than the host buffer (the FIFO holds the rest); once the
    writes stop, -200290 comes exactly when the last written sample has been generated."""
    rate, block, n_blocks = 1000.0, 1000, 30
    with DaqmxEmulator([pcie_6361()], time_scale=20.0) as emu:  # 20 kS/s of wall time
        ch = grpc.insecure_channel(emu.address)
        with tasks(ch, "ao") as (ao,):
            ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
            ao.out_stream.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION
            ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS)  # 1000 per channel
            leads = []
            for k in range(n_blocks):
                ao.write(np.full(block, 0.001 * k))
                if k == 0:
                    ao.start()
                leads.append((k + 1) * block - emu.state()["generated"])
            total = n_blocks * block
            assert emu.state()["underflows"] == 0 and not ao.is_task_done()
            assert block < max(leads) <= block + FIFO  # host buffer + FIFO: more than the buffer alone holds
            wait_for(lambda: emu.state()["underflows"] == 1)  # state() advances the card to now
            assert emu.state()["generated"] == total
            with pytest.raises(DaqError) as err:
                ao.is_task_done()
            assert err.value.error_code == -200290
            assert f"Generation stopped at sample {total} " in err.value.args[0]
        ch.close()


def test_a_reference_trigger_returns_the_pretrigger_samples_before_its_edge_and_the_rest_after(emu, channel):
    """Finite AI of 400 on the AO clock, 100 pretrigger samples, reference trigger on PFI8: an edge before the
    100 are in is ignored; until the edge nothing is available and the ring overwrites itself (no -200279);
    then the read gets AO ticks edge - 100 .. edge + 299 (through the loopback), and the task is done."""
    rate, n, total, pre = 10_000.0, 1000, 400, 100
    wave = pattern(n)
    with tasks(channel, "ao", "ai") as (ao, ai):
        ao.ao_channels.add_ao_voltage_chan("Dev1/ao0")
        ao.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=n)
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-10, max_val=10)
        ai.timing.cfg_samp_clk_timing(rate, source="/Dev1/ao/SampleClock", samps_per_chan=total)  # finite
        ai.triggers.reference_trigger.cfg_dig_edge_ref_trig("/Dev1/PFI8", pretrigger_samples=pre)
        assert ai.triggers.reference_trigger.pretrig_samples == pre
        ao.write(wave)
        emu.freeze_clock()
        ai.start()
        ao.start()
        assert control(emu.address, "fire_pfi", line="PFI8") == 0  # 0 of the 100 pretrigger samples are in
        emu.resume_clock()
        wait_for(lambda: emu.state()["generated"] >= 3 * total)
        assert ai.in_stream.avail_samp_per_chan == 0 and not ai.is_task_done()
        emu.freeze_clock()
        edge_tick = emu.state()["generated"]
        assert control(emu.address, "fire_pfi", line="PFI8") == 1
        emu.resume_clock()
        got = np.array(ai.read(number_of_samples_per_channel=-1, timeout=5.0))  # all 400 (DAQmx_Val_Auto)
        assert ai.is_task_done()
    ticks = edge_tick - pre + np.arange(total)  # AI sample 0 is AO tick 0 (AI on the AO clock from its start)
    assert got.shape == (total,) and np.max(np.abs(got - wave[(ticks - 1) % n])) <= 1e-12


def test_a_disabled_start_trigger_starts_the_task_at_once(emu, channel):
    with tasks(channel, "ai") as (ai,):
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=20)
        ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/PFI3")  # nothing ever fires PFI3
        ai.triggers.start_trigger.disable_start_trig()
        assert len(ai.read(number_of_samples_per_channel=20, timeout=5.0)) == 20
        assert ai.is_task_done()


def test_a_retriggerable_finite_ai_takes_one_record_per_edge_and_ignores_edges_during_a_record(emu, channel):
    """Retriggerable finite AI of 50 on PFI0 (the dig_start_retrig example's pattern): each rising edge gives one
    record of 50; between records no sample comes however long the wait; an edge during a record is ignored."""
    rate, record = 1000.0, 50
    with tasks(channel, "ai") as (ai,):
        ai.ai_channels.add_ai_voltage_chan("Dev1/ai0")
        ai.timing.cfg_samp_clk_timing(rate, sample_mode=AcquisitionType.FINITE, samps_per_chan=record)
        ai.triggers.start_trigger.cfg_dig_edge_start_trig("/Dev1/PFI0")
        ai.triggers.start_trigger.retriggerable = True
        ai.start()
        for k in range(1, 3):
            emu.freeze_clock()
            assert control(emu.address, "fire_pfi", line="PFI0") == 1
            assert control(emu.address, "fire_pfi", line="PFI0") == 0  # during the record: ignored
            emu.resume_clock()
            t_edge = emu.model.task("ai").own_t0 + (k - 1) * record / rate  # device time of the record's start
            wait_for(lambda t=t_edge: emu.state()["device_time_s"] > t + 3 * record / rate)
            assert ai.in_stream.avail_samp_per_chan == record and not ai.is_task_done()
            assert len(ai.read(number_of_samples_per_channel=record, timeout=1.0)) == record
