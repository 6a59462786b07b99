"""daq_driver's parameter table and the settings it makes: every reason at once, units right."""

from __future__ import annotations

import math

import pytest
from piezo_daq.parameters import DAQ_DRIVER, amplifier_mismatches, driver_settings, expand_channels
from piezo_model.parameters import defaults, node_table, resolve


def values(**kw) -> dict:
    v = defaults("daq_driver")
    v.update(kw)
    return v


def test_table_is_registered_with_the_model_and_its_defaults_are_valid():
    assert node_table("daq_driver") == DAQ_DRIVER
    s = driver_settings(values())
    assert s.ao_channels == ("Dev1/ao0",) and s.ai_channels == ("Dev1/ai0",) and s.axes == ("",)
    assert s.grpc_address == "" and s.realtime and s.ai_terminal_config == "DIFF"
    names = {p.name for p in DAQ_DRIVER}
    for required in ("device", "ao_channel", "ai_channel", "ao_range_v", "ai_range_v", "ai_terminal_config",
                     "sample_rate_hz", "block_size", "prefill_blocks", "sensor_gain_um_per_v", "sensor_offset_um",
                     "grpc_address", "drive_mode", "output_voltage_limit_v", "output_current_limit_a",
                     "load_capacitance_f", "wait_for_subscribers", "axes"):
        assert required in names


@pytest.mark.parametrize(("spec", "expected"), [
    ("ao0", ["Dev1/ao0"]),
    ("ao0:1", ["Dev1/ao0", "Dev1/ao1"]),
    ("ai0, ai2", ["Dev1/ai0", "Dev1/ai2"]),
    ("Dev2/ai3", ["Dev2/ai3"]),
    ("/Dev1/ai1:0", ["Dev1/ai1", "Dev1/ai0"]),
])
def test_channel_lists_expand_as_daqmx_writes_them(spec, expected):
    assert expand_channels(spec, "Dev1") == expected


def test_drive_limits_are_the_amplifier_builders_with_the_ao_range():
    s = driver_settings(values())
    lim = s.drive_limits
    assert (lim.drive_quantity, lim.gain, lim.input_range_v) == ("voltage", 20.0, 10.0)
    assert lim.amplifier.output_current_limit_a == 0.1 and lim.amplifier.load_capacitance_f == 15e-9
    # 0.1 A into 15 nF is 6.67 V/us at the tube: / 20 V/V at the amplifier's input, per 63 kS/s sample.
    assert s.ramp_step_v == pytest.approx(0.1 / 15e-9 / 20 / 63000.0)
    charge = driver_settings(values(drive_mode="charge_dc_accurate", ao_range_v=5.0))
    assert charge.drive_limits.drive_quantity == "charge" and charge.drive_limits.gain == pytest.approx(620e-9)
    assert charge.ramp_step_v == pytest.approx(0.1 / 620e-9 / 63000.0)
    assert charge.drive_limits.input_range_v == 5.0
    mine = driver_settings(values(amplifier_gain=50.0))
    assert mine.drive_limits.gain == 50.0


def test_axes_need_one_channel_each_and_every_reason_is_given_at_once():
    with pytest.raises(ValueError) as err:
        driver_settings(values(axes=["/piezo_x", "/piezo_y"], sensor_gain_um_per_v=0.0, grpc_address="nohost"))
    text = str(err.value)
    assert "ao_channel 'ao0' names 1 channel(s) (Dev1/ao0) for 2 axis/axes" in text
    assert "ai_channel 'ai0'" in text
    assert "sensor_gain_um_per_v must not be 0" in text
    assert "grpc_address 'nohost': expected host:port" in text
    s = driver_settings(values(axes=["/piezo_x", "/piezo_y/"], ao_channel="ao0:1", ai_channel="ai0, ai1"))
    assert s.axes == ("/piezo_x", "/piezo_y") and s.ao_channels == ("Dev1/ao0", "Dev1/ao1")


@pytest.mark.parametrize(("change", "reason"), [
    ({"axes": ["/x", "/x"]}, "axes must differ"),
    ({"axes": ["piezo x"]}, "is not a namespace"),
    ({"ao_channel": "ao0, ao0"}, "names a channel twice"),
    ({"device": "Dev1/ao0"}, "device must be a device name"),
    ({"grpc_address": "127.0.0.1:99999"}, "port out of range"),
    ({"ai_terminal_config": "SINGLE"}, "must be one of"),
    ({"prefill_blocks": 0}, "outside"),
    ({"drive_mode": "charge", "model_file": "table1_voltage"}, "amplifier:"),
])
def test_bad_values_are_refused_with_the_reason(change, reason):
    with pytest.raises(ValueError, match=reason):
        driver_settings(values(**change))


def test_timeouts_and_buffers_follow_the_block_period():
    s = driver_settings(values(sample_rate_hz=100_000.0, block_size=2000, prefill_blocks=3))
    assert s.block_period_s == pytest.approx(0.02)
    assert s.io_timeout_s == pytest.approx(7 * 0.02 + 0.25)
    assert s.ao_buffer_samples == 7 * 2000 and s.ai_buffer_samples == 200_000
    assert math.isfinite(s.input_slew_v_per_s)


def test_params_files_resolve_for_the_driver_as_ros_does(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    sample_rate_hz: 50000.0\n"
                 "/**/daq_driver:\n  ros__parameters:\n    axes: [/piezo_x, /piezo_y]\n    ao_channel: ao0:1\n"
                 "    ai_channel: ai0:1\n    grpc_address: 127.0.0.1:31763\n")
    v = resolve("daq_driver", "/piezo", [f])
    s = driver_settings(v)
    assert s.sample_rate_hz == 50000.0 and s.axes == ("/piezo_x", "/piezo_y")
    assert s.grpc_address == "127.0.0.1:31763"


def test_the_drivers_amplifier_and_the_simulated_one_must_agree_and_a_difference_names_both_values():
    amp = defaults("amplifier")
    assert amplifier_mismatches(values(), amp) == []  # the shared entries have the same defaults
    slow = values(output_current_limit_a=0.02, load_capacitance_f=30e-9)
    assert amplifier_mismatches(slow, amp) == ["output_current_limit_a: daq_driver has 0.02, amplifier has 0.1",
                                               "load_capacitance_f: daq_driver has 3e-08, amplifier has 1.5e-08"]
    # Table 1's amplifier gain is 20 V/V: the same given explicitly agrees, another does not.
    assert amplifier_mismatches(values(amplifier_gain=20.0), amp) == []
    assert amplifier_mismatches(values(amplifier_gain=25.0), amp) == [
        "amplifier_gain: daq_driver has 25.0, the amplifier's model file has 20.0"]
