"""Thermocouple channels through nidaqmx's gRPC client: NIST table values, the cold junction, units, errors.

Reference values: NIST ITS-90 Thermocouple Database (SRD 60, after Monograph 175), emf in mV with the
reference junction at 0 degC, as printed in its type K and type J tables (to 1 uV).
"""

from __future__ import annotations

import contextlib

import grpc
import nidaqmx
import numpy as np
import pytest
from grpc_client_helpers import opts
from nidaqmx.constants import AcquisitionType, CJCSource, TemperatureUnits, ThermocoupleType, UsageTypeAI
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError
from piezo_daq.emulator import DaqmxEmulator, pcie_6361
from piezo_daq.emulator.thermocouple_nist import NIST_TYPES, emf_mv, temperature_c

# (degC, mV) from the NIST tables, reference junction at 0 degC
K_TABLE = ((-100.0, -3.554), (100.0, 4.096), (200.0, 8.138), (500.0, 20.644), (1000.0, 41.276))
J_TABLE = ((-100.0, -4.633), (100.0, 5.269), (200.0, 10.779), (500.0, 27.393), (760.0, 42.919))


class ConstantInputs:
    """A backend with fixed volts on the first AI channels (the rest 0 V), whatever the AO does."""

    def __init__(self, volts, n_ai: int = 16):
        self.volts = np.zeros(n_ai)
        self.volts[:len(volts)] = volts

    def process(self, ao_volts):
        return np.repeat(self.volts[:, None], ao_volts.shape[1], axis=1)

    def observe(self, held_ao, n):
        return np.repeat(self.volts[:, None], n, axis=1)


@contextlib.contextmanager
def emulated_task(volts=(), **spec):
    """A task on an emulator whose AI inputs carry ``volts`` (ADC quantization off unless ``spec`` says)."""
    spec.setdefault("quantize", False)
    with DaqmxEmulator([pcie_6361(**spec)], backends={"Dev1": ConstantInputs(volts)}) as emu:
        channel = grpc.insecure_channel(emu.address)
        try:
            with nidaqmx.Task(grpc_options=opts(channel)) as task:
                yield task
        finally:
            channel.close()


@pytest.mark.parametrize(("tc_type", "table"), [(ThermocoupleType.K, K_TABLE), (ThermocoupleType.J, J_TABLE)])
def test_table_emfs_read_the_table_temperatures_with_the_cold_junction_at_zero(tc_type, table):
    with emulated_task([mv * 1e-3 for _, mv in table]) as task:  # each table emf on its own channel
        task.ai_channels.add_ai_thrmcpl_chan(f"Dev1/ai0:{len(table) - 1}", min_val=-150.0, max_val=1000.0,
                                             thermocouple_type=tc_type, cjc_source=CJCSource.CONSTANT_USER_VALUE,
                                             cjc_val=0.0)
        read = task.read()
    np.testing.assert_allclose(read, [t for t, _ in table], atol=0.05)


def test_the_cold_junction_emf_is_added_before_the_inverse():
    # K at 25 degC is 1.000 mV in the NIST table: a hot end at 100 degC gives 4.096 - 1.000 = 3.096 mV at the input
    with emulated_task([3.096e-3]) as task:
        task.ai_channels.add_ai_thrmcpl_chan("Dev1/ai0", thermocouple_type=ThermocoupleType.K, cjc_val=25.0)
        assert task.read() == pytest.approx(100.0, abs=0.05)


@pytest.mark.parametrize(("units", "cjc_val", "expected"), [
    (TemperatureUnits.DEG_C, 25.0, 25.0), (TemperatureUnits.DEG_F, 77.0, 77.0),
    (TemperatureUnits.K, 298.15, 298.15), (TemperatureUnits.DEG_R, 536.67, 536.67)])
def test_a_shorted_input_reads_the_cold_junction_in_the_channel_units(units, cjc_val, expected):
    # unwired AI channel (0 V) with the card's ADC quantization on, hardware-timed as NI's continuous example
    with emulated_task(quantize=True) as task:
        lo, hi = {TemperatureUnits.DEG_C: (0, 100), TemperatureUnits.DEG_F: (32, 212),
                  TemperatureUnits.K: (273.15, 373.15), TemperatureUnits.DEG_R: (491.67, 671.67)}[units]
        task.ai_channels.add_ai_thrmcpl_chan("Dev1/ai7", min_val=lo, max_val=hi, units=units,
                                             thermocouple_type=ThermocoupleType.K, cjc_val=cjc_val)
        task.timing.cfg_samp_clk_timing(1000.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=20)
        np.testing.assert_allclose(task.read(number_of_samples_per_channel=20), [expected] * 20, atol=1e-6)


def test_the_channel_reads_back_as_a_thermocouple_channel():
    with emulated_task() as task:
        chan = task.ai_channels.add_ai_thrmcpl_chan("Dev1/ai3", min_val=-20.0, max_val=300.0,
                                                    units=TemperatureUnits.DEG_F,
                                                    thermocouple_type=ThermocoupleType.J, cjc_val=68.0)
        assert chan.ai_meas_type == UsageTypeAI.TEMPERATURE_THERMOCOUPLE
        assert chan.ai_thrmcpl_type == ThermocoupleType.J
        assert chan.ai_temp_units == TemperatureUnits.DEG_F
        assert chan.ai_thrmcpl_cjc_src == CJCSource.CONSTANT_USER_VALUE
        assert chan.ai_thrmcpl_cjc_val == 68.0
        assert (chan.ai_min, chan.ai_max) == (-20.0, 300.0)
        assert (chan.ai_rng_low, chan.ai_rng_high) == (-0.1, 0.1)  # a few mV: the card's smallest range


def test_a_thermocouple_and_a_voltage_channel_share_a_task():
    with emulated_task([0.5, 4.096e-3]) as task:
        task.ai_channels.add_ai_voltage_chan("Dev1/ai0", min_val=-1.0, max_val=1.0)
        task.ai_channels.add_ai_thrmcpl_chan("Dev1/ai1", min_val=0.0, max_val=200.0,
                                             thermocouple_type=ThermocoupleType.K, cjc_val=0.0)
        task.timing.cfg_samp_clk_timing(100.0, sample_mode=AcquisitionType.FINITE, samps_per_chan=5)
        volts, temps = task.read(number_of_samples_per_channel=5)
        np.testing.assert_allclose(volts, [0.5] * 5)
        np.testing.assert_allclose(temps, [100.0] * 5, atol=0.05)


def test_an_input_beyond_the_types_range_reads_nan():
    with emulated_task([0.08]) as task:  # 80 mV: beyond type K's 54.886 mV at 1372 degC
        task.ai_channels.add_ai_thrmcpl_chan("Dev1/ai0", thermocouple_type=ThermocoupleType.K)
        assert np.isnan(task.read())


@pytest.mark.parametrize(("kwargs", "code", "named"), [
    ({"cjc_source": CJCSource.BUILT_IN}, DAQmxErrors.BUILT_IN_CJC_SRC_NOT_SUPPORTED, "BUILT_IN"),
    ({"cjc_source": CJCSource.SCANNABLE_CHANNEL},
     DAQmxErrors.CJC_CHAN_NAME_MUST_BE_SET_WHEN_CJC_SRC_IS_SCANNABLE_CHAN, "SCANNABLE_CHANNEL"),
    ({"cjc_source": CJCSource.SCANNABLE_CHANNEL, "cjc_channel": "Dev1/ai8"},
     DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT, "SCANNABLE_CHANNEL"),
    ({"thermocouple_type": ThermocoupleType.N}, DAQmxErrors.INVALID_ATTRIBUTE_VALUE, "Requested Value: N"),
    ({"thermocouple_type": ThermocoupleType.T, "max_val": 500.0}, DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
     "Thermocouple Type: T"),
])
def test_what_the_emulated_card_cannot_measure_is_an_error_naming_it(kwargs, code, named):
    with emulated_task() as task, pytest.raises(DaqError) as err:
        task.ai_channels.add_ai_thrmcpl_chan("Dev1/ai0", **kwargs)
    assert err.value.error_code == code
    assert named in str(err.value)


@pytest.mark.parametrize(("name", "table"), [("K", K_TABLE), ("J", J_TABLE)])
def test_the_nist_inverse_polynomials_alone_hold_within_their_stated_error(name, table):
    # The read path refines them on E(t) (Newton); alone they are within 0.06 degC, plus the table's 0.5 uV rounding.
    tc = NIST_TYPES[name]
    mv = [e for _, e in table]
    np.testing.assert_allclose(temperature_c(tc, mv, newton_steps=0), [t for t, _ in table], atol=0.08)
    np.testing.assert_allclose(emf_mv(tc, [t for t, _ in table]), mv, atol=5e-4)
