"""The emulated card without gRPC: underflow semantics, the data-paced clock, AI = f(AO up to n - 1), error codes."""

from __future__ import annotations

import time

import numpy as np
import pytest
from nidaqmx.constants import AcquisitionType, RegenerationMode, SampleTimingType, TerminalConfiguration, TriggerType
from nidaqmx.error_codes import DAQmxErrors
from piezo_daq.emulator.device import DeviceModel
from piezo_daq.emulator.errors import DaqmxStatus, error_string
from piezo_daq.emulator.plant import ChannelPlant, PlantBackend
from piezo_daq.emulator.spec import pcie_6361
from piezo_daq.emulator.tasks import Channel, quantize
from piezo_model.parameters import defaults
from piezo_model.sensor import InductiveSensor

LSB = 20.0 / 65536


def task_pair(model: DeviceModel, rate: float = 10_000.0, buf: int = 4096, n_ch: int = 1):
    """An AO task (continuous, regeneration off) and an AI task on its clock and start trigger, as the driver makes."""
    ao = model.task(model.create_task("ao")[0])
    ai = model.task(model.create_task("ai")[0])
    dev = model.device("Dev1")
    for task, kind in ((ao, "ao"), (ai, "ai")):
        for i in range(n_ch):
            task.channels.append(Channel(f"Dev1/{kind}{i}", f"Dev1/{kind}{i}", dev, kind, i, -10.0, 10.0,
                                          term_cfg=TerminalConfiguration.DIFF.value))
        task.timing_type = SampleTimingType.SAMPLE_CLOCK.value
        task.sample_mode = AcquisitionType.CONTINUOUS.value
        task.rate = rate
        task.actual_rate = model.coerce_rate(dev.spec, rate)
        task.samps_per_chan = buf
    ao.regen_mode = RegenerationMode.DONT_ALLOW_REGENERATION.value
    ai.clk_src = "/Dev1/ao/SampleClock"
    ai.trig_type = TriggerType.DIGITAL_EDGE.value
    ai.trig_src = "/Dev1/ao/StartTrigger"
    return ao, ai


def start(model, ao, ai, prefill):
    with model.cond:
        model.write(ao, prefill, False, 1.0)
        model.start_task(ai)
        model.start_task(ao)


def test_an_empty_fifo_stops_the_generation_at_its_last_sample_with_200290():
    model = DeviceModel([pcie_6361()], time_scale=20.0)  # 20x: 0.2 s of device time in 10 ms
    ao, ai = task_pair(model, rate=10_000.0)
    data = np.linspace(-1, 1, 1000)[None, :]
    start(model, ao, ai, data)
    time.sleep(0.05)  # 1 s of device time: the 1000 samples are long gone
    with model.cond:
        with pytest.raises(DaqmxStatus) as err:
            model.write(ao, np.zeros((1, 100)), False, 1.0)
        assert err.value.code == DAQmxErrors.GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES == -200290
        assert err.value.samps_written == 0
        assert "regeneration of old samples" in err.value.description()
        assert ao.engine.generated == 1000 and ai.ai_available() == 1000  # every written sample went out
        assert model.held_output()[0] == pytest.approx(quantize(np.array([1.0]), -10.0, 10.0, 16)[0])
        with pytest.raises(DaqmxStatus):  # latched until the task is stopped
            model.write(ao, np.zeros((1, 100)), False, 1.0)
        model.stop_task(ao)
        model.stop_task(ai)
        start(model, ao, ai, np.zeros((1, 500)))  # and it starts again
        assert ao.running and ao.error is None
    assert model.underflows == 1


def test_the_paced_clock_generates_what_is_written_and_never_underflows():
    model = DeviceModel([pcie_6361()], clock="paced")
    ao, ai = task_pair(model)
    ai.in_buf_size = 20_000
    start(model, ao, ai, np.full((1, 300), 0.5))
    time.sleep(0.05)
    with model.cond:
        assert model.generated() == 300 and ai.ai_available() == 300
        for _ in range(10):
            model.write(ao, np.ones((1, 1000)), False, 1.0)  # bigger than the buffer in total: fine, it drains
        data, k, status = model.read(ai, 10_300, 0.0)
    assert (k, status) == (10_300, 0) and model.underflows == 0
    half, one = quantize(np.array([0.5, 1.0]), -10.0, 10.0, 16)  # the 16-bit DAC's nearest codes
    assert data[0, 0] == 0.0 and np.all(data[0, 1:301] == half) and np.all(data[0, 302:] == one)


def test_a_read_waits_for_its_samples_and_times_out_with_what_there_is():
    model = DeviceModel([pcie_6361()])
    ao, ai = task_pair(model, rate=10_000.0)
    with model.cond:
        model.start_task(ai)  # armed, AO never starts: no sample clock
        data, k, status = model.read(ai, 100, 0.05)
    assert (k, status) == (0, DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE) and data.shape == (1, 0)


def test_an_input_overflow_is_reported_on_the_next_read():
    model = DeviceModel([pcie_6361()], clock="paced")
    ao, ai = task_pair(model)
    start(model, ao, ai, np.zeros((1, 100)))
    model.force_overflow()
    with model.cond, pytest.raises(DaqmxStatus) as err:
        model.read(ai, 10, 0.1)
    assert err.value.code == DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE == -200279 and err.value.samps_read == 0


@pytest.mark.parametrize(("call", "code"), [
    (lambda m: m.device("Dev9"), DAQmxErrors.INVALID_DEVICE_ID),
    (lambda m: m.resolve_physical("Dev1/ao7", "ao"), DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST),
    (lambda m: m.resolve_physical("Dev1/ai0", "ao"), DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST),
    (lambda m: m.task("nope"), DAQmxErrors.INVALID_TASK),
])
def test_unknown_devices_channels_and_tasks_are_daqmx_errors(call, code):
    with pytest.raises(DaqmxStatus) as err:
        call(DeviceModel([pcie_6361()]))
    assert err.value.code == code and error_string(code)


def test_out_of_range_and_non_finite_writes_and_an_empty_start_are_refused():
    model = DeviceModel([pcie_6361()])
    ao, ai = task_pair(model)
    with model.cond:
        with pytest.raises(DaqmxStatus) as err:
            model.start_task(ao)
        assert err.value.code == DAQmxErrors.OUTPUT_BUFFER_EMPTY
        for bad in (12.0, np.nan):
            with pytest.raises(DaqmxStatus) as err:
                model.write(ao, np.full((1, 5), bad), False, 1.0)
            assert err.value.code == DAQmxErrors.INVALID_AO_DATA_WRITE


def test_the_adc_coding_is_the_simulated_sensors():
    """A value on the sensor's 16-bit grid over +-10 um passes the card's ADC over +-10 V unchanged (1 um/V)."""
    sensor = InductiveSensor(noise_rms_um=0.0, adc_bits=16, adc_full_scale_um=10.0)
    y = sensor.process(np.random.default_rng(0).uniform(-12, 12, 10_000))
    assert np.array_equal(quantize(y.copy(), -10.0, 10.0, 16), y)
    assert quantize(np.array([10.0, -10.0, 0.5 * LSB]), -10.0, 10.0, 16).tolist() == [10 - LSB, -10.0, 0.0]


def _plant_params(**tube):
    amp = defaults("amplifier")
    t = defaults("tube_sim")
    t.update({"sensor_noise_rms": 0.0, **tube})
    return amp, t


@pytest.mark.parametrize("mode", ["voltage", "charge_dc_accurate"])
def test_ai_at_tick_n_reflects_ao_up_to_n_minus_1(mode):
    amp, tube = _plant_params(hysteresis_enabled=False)
    amp["drive_mode"] = mode
    base = np.zeros(200)
    poked = base.copy()
    poked[100] = 1.0
    outs = []
    for u in (base, poked):
        plant = ChannelPlant(amp, tube, 63000.0)
        outs.append(np.concatenate([plant.process(u[:57]), plant.process(u[57:])]))
    assert np.array_equal(outs[0][:101], outs[1][:101])  # sample 100 is not seen at 100 ...
    assert outs[1][101] != outs[0][101]  # ... but at 101


def test_the_card_chain_is_the_simulators_chain_bit_for_bit():
    """amplifier -> tube -> sensor (+ noise, seed) -> the card's ADC at 1 um/V == the simulator's chain with its ADC."""
    from piezo_model.builders.amplifier import amplifier_from_params
    from piezo_model.builders.plant import plant_from_params

    amp, tube = _plant_params(sensor_noise_rms=0.03, truth_resonance_shift=-0.01, truth_damping_scale=1.3, seed=7)
    u = 3.0 * np.sin(2 * np.pi * 75 * np.arange(8192) / 63000.0)
    sim_amp, sim_plant = amplifier_from_params(amp), plant_from_params(tube)
    sim = np.concatenate([sim_plant.process("voltage", sim_amp.process(u[i:i + 1024])[0])[0]
                          for i in range(0, len(u), 1024)])
    backend = PlantBackend(2, 16, [(amp, tube)], rate_hz=63000.0)
    ai = np.concatenate([backend.process(np.vstack([u[i:i + 333], np.zeros(len(u[i:i + 333]))]))[0]
                         for i in range(0, len(u), 333)])  # other chunking: the card advances per call
    card = quantize(ai, -10.0, 10.0, 16)
    assert np.array_equal(card, sim)


def test_the_backend_rebuilds_at_the_cards_rate_and_observes_without_stepping():
    amp, tube = _plant_params()
    backend = PlantBackend(2, 16, [(amp, tube), (amp, dict(tube, seed=2))], rate_hz=63000.0)
    first = backend.plants[0]
    backend.start(63000.0)
    assert backend.plants[0] is first  # same rate: the state lives on
    backend.start(63011.97)
    assert backend.plants[0] is not first and backend.rate_hz == 63011.97
    out = backend.process(np.full((2, 500), 1.0))
    seen = backend.observe(np.zeros(2), 10)
    assert np.all(seen[0] == out[0, -1]) and np.all(seen[1] == out[1, -1]) and np.all(seen[2:] == 0.0)


def test_the_card_tubes_hysteresis_follows_the_amplifier_as_in_the_simulated_graph():
    """Behind a DC-accurate amplifier the tube lets H_vq through below 1/(2 pi R_L C_L); behind the others not."""
    from piezo_model.drives import charge_crossover_hz

    amp, tube = _plant_params()
    for mode in ("voltage", "charge", "charge_dc_accurate"):
        amp["drive_mode"] = mode
        plant = ChannelPlant(amp, tube, 63000.0)
        want = charge_crossover_hz(amp)
        assert plant.plant.tubes["charge"].charge_crossover_hz == want
        assert (want > 0) == (mode == "charge_dc_accurate")
