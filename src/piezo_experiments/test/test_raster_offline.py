"""A raster scan through the offline chain: the streams are the chain's own, and small versions of the image claims.

The claims of issue 22, on rasters small enough for a unit test (8-32 lines); the full 128-line
figures come from ``method_grid``.
"""

import numpy as np
import pytest
from piezo_bringup.graph import default_params_file
from piezo_bringup.offline_chain import node_parameters, simulate
from piezo_experiments.common import params_path
from piezo_experiments.raster.offline import (
    lead_samples,
    path_linearity_percent,
    raster_images,
    raster_metrics,
    run_axis,
    run_raster,
)
from piezo_feedforward.raster import RasterScan
from piezo_model.sample import Grating

GRATING = Grating()
PAPER = params_path("paper.yaml")
#: Truth = model: no hysteresis, no sensor noise or ADC, the tube exactly as the feedforward's model.
TRUTH_IS_MODEL = {"tube_sim": {"hysteresis_enabled": False, "sensor_noise_rms": 0.0, "adc_bits": 0,
                               "truth_resonance_shift": 0.0, "truth_damping_scale": 1.0, "truth_gain_error": 0.0}}


def metrics_of(scan, drive, feedforward, params_files=PAPER, overrides=None):
    run = run_raster(scan, GRATING, drive, feedforward, params_files, overrides)
    images = raster_images(run, GRATING)
    return run, images, raster_metrics(images, GRATING)


def test_measured_position_is_the_chains_own_stream_bit_for_bit(tmp_path):
    scan = RasterScan(lines=4, pixels_per_line=64, line_rate_hz=150.0, flyback_lines=1)
    params = node_parameters([default_params_file(), *PAPER], "voltage", "dc_gain")
    lead, n = lead_samples(scan), scan.image_samples
    true, measured = run_axis(params, scan.fast, lead, n, tmp_path)
    # The same chain, its own sensor: what tube_sim publishes.
    path = tmp_path / "own.npy"
    np.save(path, scan.fast.samples(-lead, scan.fast.period_samples))
    p = {node: dict(v) for node, v in params.items()}
    p["trajectory_generator"].update(trajectory="file", waveform_file=str(path), offset_um=0.0, start_sample=0)
    own = simulate(p, lead + n + 4096)["measured_position"][lead:lead + n]
    assert np.array_equal(measured, own)
    noise = measured - true
    assert np.sqrt(np.mean(noise**2)) == pytest.approx(params["tube_sim"]["sensor_noise_rms"], rel=0.15)


def test_truth_is_model_integrated_image_equals_the_true_sample_to_the_pixel():
    scan = RasterScan(lines=16, pixels_per_line=64, line_rate_hz=75.0, fast_shape="smoothed", flyback_lines=2)
    run, images, m = metrics_of(scan, "charge", "optimal", (), TRUTH_IS_MODEL)
    assert np.max(np.abs(run.true_um - run.desired_um)) < 2e-3       # under 2 nm: the inverse is exact here
    half = np.mean(GRATING.levels_um)
    for d in ("trace", "retrace"):
        image, truth = images[("open_loop", d)].height_um, images[("truth", d)].height_um
        assert np.array_equal(image < half, truth < half)             # every pixel on the same side of the edge
        got = m["open_loop"][d]
        assert got["edges_x"] == got["edges_x_truth"] == 8 and got["edges_y"] == got["edges_y_truth"] > 0
        for key in ("linearity_x_percent", "linearity_y_percent", "pitch_error_x_percent", "pitch_error_y_percent"):
            assert abs(got[key]) < 0.01
        assert got["rms_height_error_nm"] < 1.0
    assert abs(m["open_loop"]["trace_retrace_offset_nm"]) < 0.5


def test_at_75_hz_the_integrated_method_keeps_the_fast_axis_linear():
    scan = RasterScan(lines=16, pixels_per_line=128, line_rate_hz=75.0, fast_shape="smoothed", flyback_lines=2)
    integrated = metrics_of(scan, "charge", "optimal")[2]["open_loop"]["trace"]
    voltage_dc = metrics_of(scan, "voltage", "dc")[2]["open_loop"]["trace"]
    assert integrated["edges_x"] == 8 and integrated["linearity_x_percent"] <= 2.0
    # Voltage / DC gain rings the 213 Hz mode (3 x 75 Hz is near it): its image loses edges, so its
    # linearity error is a lower bound, and still several times the integrated method's.
    assert voltage_dc["linearity_x_percent"] >= 3.0 * integrated["linearity_x_percent"]


@pytest.fixture(scope="module")
def at_10_hz():
    # 32 lines: rows 0.125 um apart, four through each band of pits (8 lines would put every row on a
    # pit's edge); with fewer rows the reconstruction's edges carry more of the 30 nm sensor noise.
    scan = RasterScan(lines=32, pixels_per_line=128, line_rate_hz=10.0, fast_shape="smoothed", flyback_lines=2)
    return {method: metrics_of(scan, method, "dc") for method in ("voltage", "charge")}


def test_at_10_hz_charge_drive_halves_the_fast_axis_linearity_error(at_10_hz):
    voltage = at_10_hz["voltage"][2]["open_loop"]["trace"]["linearity_x_percent"]
    charge = at_10_hz["charge"][2]["open_loop"]["trace"]["linearity_x_percent"]
    assert voltage > 1.0            # the hysteresis of voltage drive bends the lines (Fig. 4(a))
    assert charge <= 0.5 * voltage


def test_at_10_hz_the_measured_position_reconstruction_cuts_the_linearity_error_five_fold(at_10_hz):
    for direction in ("trace", "retrace"):
        open_loop = at_10_hz["voltage"][2]["open_loop"][direction]["linearity_x_percent"]
        measured = at_10_hz["voltage"][2]["measured"][direction]["linearity_x_percent"]
        assert measured <= open_loop / 5


def test_at_10_hz_the_slow_axis_of_charge_drive_shows_the_hysteresis_that_returns_below_the_crossover(at_10_hz):
    # The slow axis runs at 10 Hz / 34 lines = 0.29 Hz, below the DC-accurate amplifier's 1.06 Hz:
    # it imposes the voltage there, and the tip's y path is bent as much as with voltage drive.
    voltage, charge = (path_linearity_percent(at_10_hz[m][0], axis=1) for m in ("voltage", "charge"))
    assert voltage > 2.0
    assert charge >= 0.8 * voltage
    # The fast axis (10 Hz, ten times the crossover) keeps charge drive's small hysteresis.
    assert path_linearity_percent(at_10_hz["charge"][0], axis=0) <= 0.5 * path_linearity_percent(
        at_10_hz["voltage"][0], axis=0)
