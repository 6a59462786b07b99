"""The tube during a stop from full range (+-2 um), without ROS: the amplifier's stop ramp into the simulated tube.

The offline chain (trajectory -> feedforward -> amplifier, the graph's cores and parameters) drives the
tube on a +-2 um triangle; at a block boundary the amplifier stops (:meth:`AmplifierCore.ramp_to_zero`,
what ``deactivate`` publishes) and the tube model (Table 1 truth, no sensor noise, so that what is left
is the tube's own motion) takes the ramp and then rest. Stops at many phases of the triangle.

- 10 Hz (the paper's trajectory): every drive step of the stop is a small fraction of a volt, the
  position stays within the range it tracked, and the ringing after the ramp is below the sensor noise
  of the shipped parameters.
- 100 Hz (the tube is moving at 0.8 mm/s): the tube's own motion at the stop rings down with the mode's
  time constant whatever the drive does (a drive that holds its last value rings as much), so the check
  is what the ramp adds to a hold: below the sensor noise, and no excursion beyond the hold's.
"""

from __future__ import annotations

import numpy as np
import pytest
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_charge_amp.core import AmplifierCore
from piezo_model.builders.plant import plant_from_params, truth_model

BLOCK = 1024
RUN_S = 0.3          # stops begin here: the start transient has decayed (mode time constant 31 ms)
WINDOW_S = 0.05      # ringing measured over this long after the ramp
SHIPPED_NOISE_UM = node_parameters([default_params_file()])["tube_sim"]["sensor_noise_rms"]


def chain(frequency_hz: float, feedforward_mode: str) -> tuple[dict, np.ndarray]:
    """Parameters (tube without sensor noise or hysteresis) and the amplifier_input stream of a +-2 um triangle."""
    overrides = {"trajectory_generator": {"frequency_hz": frequency_hz, "amplitude_um": 2.0},
                 "tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.0, "adc_bits": 0}}
    params = node_parameters([default_params_file()], feedforward_mode=feedforward_mode, overrides=overrides)
    fs = params["amplifier"]["sample_rate_hz"]
    return params, simulate(params, int((RUN_S + 0.25) * fs))["amplifier_input"]


def stop_after(params: dict, u: np.ndarray, n_blocks: int) -> tuple[np.ndarray, int]:
    """Drive of ``n_blocks`` input blocks, the amplifier's stop ramp and 0.1 s at rest; and the ramp's length."""
    amp = AmplifierCore(params["amplifier"])
    fs = amp.sample_rate_hz
    drive = [amp.process(k * BLOCK, u[k * BLOCK:(k + 1) * BLOCK], fs)[1] for k in range(n_blocks)]
    ramp = [b for _, b in amp.ramp_to_zero()]
    n_ramp = sum(len(b) for b in ramp)
    return np.concatenate(drive + ramp + [np.zeros(int(0.1 * fs))]), n_ramp


def position(params: dict, drive: np.ndarray) -> np.ndarray:
    return plant_from_params(params["tube_sim"]).process("voltage", drive)[0]


def stops(params: dict, frequency_hz: float) -> range:
    """Block boundaries over two periods of the triangle after RUN_S: many phases of it."""
    fs = params["amplifier"]["sample_rate_hz"]
    first = int(RUN_S * fs) // BLOCK
    return range(first, first + max(12, int(2 * fs / frequency_hz) // BLOCK + 1))


@pytest.mark.parametrize("feedforward_mode", ["dc_gain", "optimal_inverse"])
def test_a_stop_from_the_10_hz_triangle_is_smooth_stays_in_range_and_rings_below_the_noise(feedforward_mode):
    params, u = chain(10.0, feedforward_mode)
    fs = params["amplifier"]["sample_rate_hz"]
    period = int(fs / 10.0)
    worst_step, worst_rms, worst_beyond = 0.0, 0.0, -np.inf
    for n_blocks in stops(params, 10.0):
        drive, n_ramp = stop_after(params, u, n_blocks)
        stop = n_blocks * BLOCK
        x = position(params, drive)
        # The drive during the stop, from the last sample sent through the ramp (the running drive itself
        # moves up to 0.11 V per sample on this triangle).
        worst_step = max(worst_step, float(np.max(np.abs(np.diff(drive[stop - 1:])))))
        # The position stays within the range the tube tracked over the last period.
        worst_beyond = max(worst_beyond, float(np.max(np.abs(x[stop:])) - np.max(np.abs(x[stop - period:stop]))))
        after = x[stop + n_ramp:stop + n_ramp + int(WINDOW_S * fs)]
        worst_rms = max(worst_rms, float(np.sqrt(np.mean(after ** 2))))
    assert worst_step <= 0.07, worst_step   # 133 V * sin(pi / 6300) = 0.066 V; a step would be up to 133 V
    assert worst_beyond <= 1e-3, worst_beyond                             # within the range, to 1 nm
    assert worst_rms < 0.5 * SHIPPED_NOISE_UM, (worst_rms, SHIPPED_NOISE_UM)


@pytest.mark.parametrize("feedforward_mode", ["dc_gain", "optimal_inverse"])
def test_a_stop_from_a_100_hz_triangle_adds_ringing_below_the_noise_to_what_a_hold_leaves(feedforward_mode):
    params, u = chain(100.0, feedforward_mode)
    fs = params["amplifier"]["sample_rate_hz"]
    dc_gain_um_per_v = truth_model(params["tube_sim"], "voltage").split()[1].dc_gain()
    worst_step, worst_added, worst_beyond = 0.0, 0.0, -np.inf
    for n_blocks in stops(params, 100.0):
        drive, n_ramp = stop_after(params, u, n_blocks)
        stop = n_blocks * BLOCK
        held = drive.copy()
        held[stop:] = drive[stop - 1]   # the same stop, had the drive held its last value
        x, x_held = position(params, drive), position(params, held)
        worst_step = max(worst_step, float(np.max(np.abs(np.diff(drive[stop - 1:])))))
        worst_beyond = max(worst_beyond, float(np.max(np.abs(x[stop:])) - np.max(np.abs(x_held[stop:]))))
        # What the ramp adds, less its static effect (the drive is then 0, not the held value).
        w = slice(stop + n_ramp, stop + n_ramp + int(WINDOW_S * fs))
        added = (x - x_held)[w] - dc_gain_um_per_v * (drive - held)[w]
        worst_added = max(worst_added, float(np.sqrt(np.mean(added ** 2))))
    assert worst_step <= 0.07, worst_step
    assert worst_beyond <= 1e-3, worst_beyond
    assert worst_added < 0.1 * SHIPPED_NOISE_UM, (worst_added, SHIPPED_NOISE_UM)
