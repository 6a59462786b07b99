"""Raster trajectories: both axes on one clock, periodic frames, staircase and ramp, the sample -> pixel mapping."""

import math

import numpy as np
import pytest
from piezo_feedforward.raster import RasterScan
from piezo_feedforward.trajectories import FilteredTriangle

FS = 63000.0


def small(**kw):
    args = dict(lines=8, pixels_per_line=32, line_rate_hz=75.0, scan_size_um=(4.0, 2.0), offset_um=(0.5, -1.0),
                flyback_lines=2)
    args.update(kw)
    return RasterScan(**args)


@pytest.mark.parametrize("fast,slow", [("triangle", "staircase"), ("smoothed", "ramp")])
def test_frames_repeat_and_blocks_are_contiguous(fast, slow):
    s = small(fast_shape=fast, slow_shape=slow)
    assert s.line_samples == 840 and s.frame_samples == 840 * 10
    x, y = s.samples(0, s.frame_samples)
    x2, y2 = s.samples(3 * s.frame_samples, s.frame_samples)
    np.testing.assert_allclose(x2, x, atol=1e-12)
    np.testing.assert_allclose(y2, y, atol=1e-12)
    cuts = [1, 333, 1024, 5000]
    xb = np.concatenate([s.samples(a, b - a)[0] for a, b in zip([0, *cuts], [*cuts, s.frame_samples])])
    np.testing.assert_array_equal(xb, x)
    xp, yp = s.samples(-100, 100)        # negative indices: the end of the previous frame
    np.testing.assert_allclose(xp, x[-100:], atol=1e-12)
    np.testing.assert_allclose(yp, y[-100:], atol=1e-12)
    assert s.fast.period_samples == s.line_samples and s.slow.period_samples == s.frame_samples


def test_triangle_fast_axis_trace_rises_retrace_falls_over_the_scan():
    s = small()
    x = s.fast.samples(0, s.line_samples + 1)
    left, right = 0.5 - 2.0, 0.5 + 2.0
    assert x[0] == pytest.approx(left) and x[s.line_samples // 2] == pytest.approx(right)
    assert x[-1] == pytest.approx(left)
    half = s.line_samples // 2
    assert np.all(np.diff(x[:half + 1]) > 0) and np.all(np.diff(x[half:]) < 0)
    np.testing.assert_allclose(np.diff(x[:half + 1]), 4.0 / half)        # constant speed


def test_smoothed_fast_axis_is_the_papers_triangle_from_the_left_edge():
    s = small(fast_shape="smoothed", line_rate_hz=10.0, pixels_per_line=128)
    tri = FilteredTriangle(10.0, amplitude_um=2.0, offset_um=0.5, harmonics=3, sample_rate_hz=FS)
    quarter = s.line_samples // 4
    np.testing.assert_allclose(s.fast.samples(0, 5000), tri.samples(-quarter, 5000), atol=1e-12)
    x = s.fast.samples(0, s.line_samples)
    assert x.min() == pytest.approx(-1.5) and x.max() == pytest.approx(2.5)
    assert x[0] == pytest.approx(-1.5)


def test_staircase_holds_each_line_at_its_row_and_steps_with_bounded_slope():
    s = small(step_fraction=0.1)
    y = s.slow.samples(0, s.frame_samples)
    dy = s.pixel_size_um[1]
    rows = s.y_centres_um
    np.testing.assert_allclose(rows, -2.0 + dy * (np.arange(8) + 0.5))
    step = int(0.1 * s.line_samples)
    for j in range(s.lines):
        held = y[j * s.line_samples + step // 2 + 1:(j + 1) * s.line_samples - step // 2 - 1]
        np.testing.assert_allclose(held, rows[j], atol=1e-12)
    # Step into line j: centred on the line's start, raised cosine of `step` samples; half way at the boundary.
    assert y[3 * s.line_samples] == pytest.approx(0.5 * (rows[2] + rows[3]))
    steepest = np.max(np.abs(np.diff(y[:s.image_samples])))
    assert steepest == pytest.approx(math.pi / 2 * dy / step, rel=0.01)
    # The flyback returns to the first row along a raised cosine: no jump, slope pi/2 x span / duration at most.
    fly = np.r_[y[s.image_samples - 1:], y[0]]
    span = rows[-1] - rows[0]
    assert np.max(np.abs(np.diff(fly))) == pytest.approx(math.pi / 2 * span / (2 * s.line_samples), rel=1e-3)
    assert y[-1] == pytest.approx(rows[0], abs=1e-5)    # a raised cosine one sample before its end


def test_ramp_crosses_each_row_at_its_line_centre():
    s = small(slow_shape="ramp")
    y = s.slow.samples(0, s.frame_samples)
    centres = (np.arange(s.lines) * s.line_samples + s.line_samples // 2)
    np.testing.assert_allclose(y[centres], s.y_centres_um, atol=1e-12)
    slope = np.diff(y[:s.image_samples])
    np.testing.assert_allclose(slope, s.pixel_size_um[1] / s.line_samples, rtol=1e-9)
    jump = np.max(np.abs(np.diff(np.r_[y, y[0]])))
    assert jump < 1.5 * s.scan_size_um[1] / (s.flyback_lines * s.line_samples) * 2   # smooth flyback, no step


@pytest.mark.parametrize("fast", ["triangle", "smoothed"])
def test_index_places_samples_in_the_pixel_of_their_desired_x(fast):
    s = small(fast_shape=fast, pixels_per_line=128, line_rate_hz=150.0)
    x, _ = s.samples(0, s.frame_samples)
    ix = s.index(0, s.frame_samples)
    left = 0.5 - 2.0
    inside = (x >= left + ix.pixel * s.pixel_size_um[0] - 1e-12) & (x <= left + (ix.pixel + 1) * s.pixel_size_um[0]
                                                                     + 1e-12)
    assert np.all(inside)
    np.testing.assert_array_equal(ix.line[:s.image_samples], np.repeat(np.arange(s.lines), s.line_samples))
    assert np.all(ix.line[s.image_samples:] == -1)
    rising = np.diff(np.r_[x, x[0]]) > 0
    np.testing.assert_array_equal(ix.retrace[:s.image_samples], ~rising[:s.image_samples])
    for j in range(s.lines):                         # every pixel of every line gets a sample, both ways
        for back in (False, True):
            sel = (ix.line == j) & (ix.retrace == back)
            assert np.all(np.bincount(ix.pixel[sel], minlength=128) >= 1)


@pytest.mark.parametrize("kwargs,match", [
    (dict(line_rate_hz=11.0), "whole multiple"),
    (dict(line_rate_hz=63000 / 842 * 2, fast_shape="smoothed"), "whole multiple of 4"),
    (dict(pixels_per_line=512), "more than a pixel"),
    (dict(lines=1), "lines"),
    (dict(scan_size_um=(4.0, 0.0)), "scan_size_um"),
    (dict(fast_shape="sine"), "fast_shape"),
    (dict(slow_shape="spiral"), "slow_shape"),
    (dict(step_fraction=1.0), "step_fraction"),
    (dict(flyback_lines=0), "flyback_lines"),
])
def test_parameters_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        small(**kwargs)
