"""Raster images and their metrics on synthetic scans with known distortions; .gwy files read back with gwyfile."""

import gwyfile
import numpy as np
import pytest
from piezo_experiments.raster.gwy import read_gwy, write_gwy
from piezo_experiments.raster.images import measured_image, open_loop_image, truth_image
from piezo_experiments.raster.metrics import crossings, line_fit, pair_metrics
from piezo_feedforward.raster import RasterScan
from piezo_model.sample import Grating, HeightMap

GRATING = Grating()          # 1 um pitch, 0.5 um pits, 100 nm deep, 8 edges per axis in +-2 um


@pytest.fixture(scope="module")
def scan():
    # 5 samples per pixel along a line: the edges' sub-pixel positions are good to about 0.1 pixel (3 nm).
    return RasterScan(lines=32, pixels_per_line=128, line_rate_hz=25.0, flyback_lines=2)


def images(scan, true_x):
    """Open-loop, measured (sensor = truth) and truth images when the tip is at (true_x(x_d, retrace), y_d)."""
    n = scan.image_samples
    xd, yd = scan.samples(0, n)
    ix = scan.index(0, n)
    xt = true_x(xd, ix.retrace)
    h = GRATING.height_um(xt, yd)
    out = {}
    for d in ("trace", "retrace"):
        out[d] = (open_loop_image(scan, ix, h, d), measured_image(scan, ix, xt, yd, h, d),
                  truth_image(scan, ix, xd, yd, GRATING, d))
    return out


def metrics(imgs, which):
    k = {"open_loop": 0, "measured": 1}[which]
    return pair_metrics(imgs["trace"][k], imgs["retrace"][k], imgs["trace"][2], imgs["retrace"][2], GRATING)


def test_crossings_are_interpolated_between_pixel_centres():
    pos, pol = crossings([0.0, 0.0, -0.1, -0.1, np.nan, 0.0, -0.1, 0.0], np.arange(8.0), -0.05)
    np.testing.assert_allclose(pos, [1.5, 5.5, 6.5])          # none across the NaN at 4
    np.testing.assert_array_equal(pol, [-1, -1, 1])
    pos, _ = crossings([0.0, -0.08, -0.1], [0.0, 1.0, 2.0], -0.05)
    assert pos[0] == pytest.approx(0.625)


def test_open_loop_image_is_the_mean_per_pixel(scan):
    n = scan.image_samples
    ix = scan.index(0, n)
    value = np.arange(n, dtype=float)
    img = open_loop_image(scan, ix, value, "trace")
    sel = (ix.line == 5) & (ix.pixel == 17) & ~ix.retrace
    assert img.height_um[5, 17] == pytest.approx(value[sel].mean())
    assert img.samples_per_pixel[5, 17] == np.count_nonzero(sel) >= 1
    assert img.size_um == pytest.approx((4.0, 4.0)) and img.corner_um == pytest.approx((-2.0, -2.0))


def test_a_perfect_scan_has_no_error(scan):
    m = metrics(images(scan, lambda x, back: x), "open_loop")
    for d in ("trace", "retrace"):
        assert m[d]["edges_x"] == m[d]["edges_x_truth"] == 8 and m[d]["edges_y"] == 8
        assert not m[d]["folded_x"] and not m[d]["folded_y"]
        for key in ("pitch_error_x_percent", "linearity_x_percent", "pitch_error_y_percent", "linearity_y_percent",
                    "rms_height_error_nm"):
            assert abs(m[d][key]) < 1e-9
    assert abs(m["trace_retrace_offset_nm"]) < 1e-9


def test_a_lag_shows_as_trace_retrace_offset_not_as_nonlinearity(scan):
    # The tip lags the command by 50 nm in the scan direction: the trace sees each edge 50 nm late
    # (at x_d = e + 0.05), the retrace 50 nm late the other way. Tolerances: 0.1 pixel (3 nm) per edge
    # and image, the sub-pixel interpolation's accuracy.
    m = metrics(images(scan, lambda x, back: np.where(back, x + 0.05, x - 0.05)), "open_loop")
    assert m["trace_retrace_offset_nm"] == pytest.approx(100.0, abs=8.0)
    assert m["trace"]["linearity_x_percent"] < 0.15 and abs(m["trace"]["pitch_error_x_percent"]) < 0.15


def test_a_scale_error_is_a_pitch_error(scan):
    m = metrics(images(scan, lambda x, back: 1.02 * x), "open_loop")
    # The tip covers 2 % more than commanded: features look 1 / 1.02 as far apart.
    assert m["trace"]["pitch_error_x_percent"] == pytest.approx(100 * (1 / 1.02 - 1), abs=0.1)
    assert m["trace"]["linearity_x_percent"] < 0.15
    assert abs(m["trace"]["pitch_error_y_percent"]) < 0.15


def test_a_bow_is_a_linearity_error_and_the_measured_positions_remove_it(scan):
    c = 0.05   # x_true = x_d + c (x_d^2 - 4) / 4: 50 nm behind at the centre, on target at the edges

    def bow(x, back):
        return x + c * (x**2 - 4.0) / 4.0

    imgs = images(scan, bow)
    m = metrics(imgs, "open_loop")
    # Expected: the image shows edge e where bow(x_d) = e; fit those x_d against e.
    e, _ = GRATING.edges_um("x", -2.0, 2.0)
    xd = np.array([_invert(bow, v) for v in e])
    pitch, linearity = line_fit(e, xd, 4.0)
    assert m["trace"]["linearity_x_percent"] == pytest.approx(linearity, abs=0.1)
    assert linearity > 0.5
    assert m["trace"]["pitch_error_x_percent"] == pytest.approx(pitch, abs=0.1)
    r = metrics(imgs, "measured")
    assert r["trace"]["linearity_x_percent"] < 0.1 * linearity
    assert abs(r["trace"]["pitch_error_x_percent"]) < 0.1


def test_a_tip_moving_backwards_folds_the_image(scan):
    # A 0.3 um, 5-cycle ripple along the line: the tip runs backwards where the ripple's slope beats the
    # scan's, and crosses some edges three times.
    m = metrics(images(scan, lambda x, back: x + 0.3 * np.sin(2 * np.pi * 5 * (x + 2) / 4)), "open_loop")
    assert m["trace"]["folded_x"] and not m["trace"]["folded_y"]


def _invert(f, value, lo=-3.0, hi=3.0):
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid, False) < value else (lo, mid)
    return 0.5 * (lo + hi)


def test_measured_image_places_each_sample_where_the_sensor_saw_it(scan):
    # A tilted plane, h = 0.02 x - 0.01 y + 0.003 (a 2 x 2 height map spanning more than the scan is
    # exactly that plane): linear interpolation from the samples' own positions reproduces it at every
    # pixel centre, however irregular the tip's path; placing samples at their pixel centres would not.
    def plane(x, y):
        return 0.02 * x - 0.01 * y + 0.003

    corners = np.array([-2.5, 2.5])
    sample = HeightMap(plane(corners[None, :], corners[:, None]), size_um=(10.0, 10.0), corner_um=(-5.0, -5.0))
    n = scan.image_samples
    xd, yd = scan.samples(0, n)
    ix = scan.index(0, n)
    xt, yt = xd + 0.1 * np.sin(2 * xd), yd + 0.03 * np.cos(5 * xd)
    img = measured_image(scan, ix, xt, yt, sample.height_um(xt, yt), "retrace")
    want = plane(scan.x_centres_um[None, :], scan.y_centres_um[:, None])
    ok = np.isfinite(img.height_um)
    assert ok.mean() > 0.9          # NaN only at the ends the tip falls short of
    np.testing.assert_allclose(img.height_um[ok], want[ok], rtol=0, atol=1e-9)


def test_measured_image_is_nan_where_the_tip_never_went(scan):
    imgs = images(scan, lambda x, back: 0.8 * x)      # the tip covers 80 % of the scan
    img = imgs["trace"][1]
    valid = np.isfinite(img.height_um)
    cols = np.flatnonzero(valid.all(axis=0))
    assert img.x_centres_um[cols].min() > -1.65 and img.x_centres_um[cols].max() < 1.65
    assert 0.78 < valid.mean() < 0.84
    m = metrics(imgs, "measured")
    assert np.isfinite(m["trace"]["rms_height_error_nm"]) and m["trace"]["valid_pixel_fraction"] == valid.mean()


def test_gwy_file_holds_sizes_in_metres_units_titles_and_masks(scan, tmp_path):
    imgs = images(scan, lambda x, back: 0.8 * x)
    ol, meas = imgs["trace"][0], imgs["trace"][1]
    path = write_gwy(tmp_path / "scan.gwy", [("open loop, trace", ol), ("measured, trace", meas)],
                     {"method": "charge_ff", "line_rate_hz": 150})
    raw = gwyfile.load(str(path))                      # read back with gwyfile itself
    field = raw["/0/data"]
    assert (field["xres"], field["yres"]) == (128, 32)
    assert field["xreal"] == pytest.approx(4e-6) and field["yreal"] == pytest.approx(4e-6)
    assert field["xoff"] == pytest.approx(-2e-6) and field["yoff"] == pytest.approx(-2e-6)
    assert field["si_unit_xy"]["unitstr"] == "m" and field["si_unit_z"]["unitstr"] == "m"
    np.testing.assert_allclose(field.data, ol.height_um * 1e-6, rtol=1e-12)
    assert raw["/0/data/title"] == "open loop, trace" and raw["/0/meta"]["method"] == "charge_ff"
    back = read_gwy(path)
    assert [c["title"] for c in back] == ["open loop, trace", "measured, trace"]
    nan = ~np.isfinite(meas.height_um)
    assert nan.any() and back[0]["mask"] is None
    np.testing.assert_array_equal(back[1]["mask"], nan)
    np.testing.assert_allclose(back[1]["data_m"][~nan], meas.height_um[~nan] * 1e-6, rtol=1e-12)
    assert np.all(np.isfinite(back[1]["data_m"]))
    with pytest.raises(ValueError):
        write_gwy(tmp_path / "scan.png", [("x", ol)])
