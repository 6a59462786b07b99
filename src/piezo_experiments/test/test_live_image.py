"""The live raster image: the open-loop image of the offline raster, built block by block."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from piezo_bringup.live_image import LiveRasterImage, raster_geometry
from piezo_bringup.live_view import SampleHistory
from piezo_experiments.raster.images import open_loop_image
from piezo_feedforward.raster import RasterAxis, RasterScan

FS = 63000.0
BLOCK = 1024


def scan(**kw) -> RasterScan:
    # 400 samples per line, 8 lines + 2 flyback: a frame of 4000 samples.
    args = dict(lines=8, pixels_per_line=16, line_rate_hz=FS / 400, scan_size_um=(4.0, 3.0), offset_um=(0.5, -1.0),
                flyback_lines=2, sample_rate_hz=FS)
    args.update(kw)
    return RasterScan(**args)


def geometry_of(s: RasterScan):
    """What the view gets: the fast axis' TrajectoryInfo fields (as the generator fills them) and its own lines."""
    axis = RasterAxis(s, "raster_fast")
    freq = axis.cycles_per_period * FS / axis.period_samples
    return raster_geometry("raster_fast", FS, freq, axis.period_samples, axis.amplitude_um, axis.offset_um,
                           s.lines, s.pixels_per_line)


def stream(image: LiveRasterImage, s: RasterScan, first: int, n: int, height: np.ndarray, desired_lag_blocks=0):
    """Blocks of desired x into a history and of height into the image, desired ``desired_lag_blocks`` behind."""
    history = SampleHistory(1 << 16)
    x = s.fast.samples(first, n)
    starts = list(range(0, n, BLOCK))
    for k, a in enumerate(starts):
        image.add_height(first + a, height[a:a + BLOCK], FS, history.take, history.end or first)
        lagged = k - desired_lag_blocks
        if lagged >= 0:
            b = starts[lagged]
            history.add(first + b, x[b:b + BLOCK])
            image.place_ready(history.take, history.end)
    for b in starts[len(starts) - desired_lag_blocks:] if desired_lag_blocks else []:
        history.add(first + b, x[b:b + BLOCK])
        image.place_ready(history.take, history.end)
    return history


@pytest.mark.parametrize("lag", [0, 3])
def test_a_streamed_frame_is_the_offline_open_loop_image_of_that_frame(lag):
    s = scan()
    rng = np.random.default_rng(4)
    first = -1500                                       # the previous frame's end, as the raster command starts
    n = 1500 + s.frame_samples + 300                    # the frame, and 300 samples of the next one
    height = rng.normal(0.0, 0.01, n)
    image = LiveRasterImage()
    image.set_geometry(geometry_of(s))
    stream(image, s, first, n, height, desired_lag_blocks=lag)
    frame = slice(1500, 1500 + s.frame_samples)
    index = s.index(0, s.frame_samples)
    for direction in ("trace", "retrace"):
        offline = open_loop_image(s, index, height[frame], direction).height_um
        live = image.height_um(direction)
        if direction == "trace":
            # The next frame's first 300 samples (line 0's trace: 200 samples, then 100 of its retrace)
            # replaced line 0; the rest is this frame's.
            nxt = s.index(s.frame_samples, 300)
            offline[0] = open_loop_image(s, nxt, height[-300:], "trace").height_um[0]
        else:
            nxt = s.index(s.frame_samples, 300)
            offline[0] = open_loop_image(s, nxt, height[-300:], "retrace").height_um[0]
        np.testing.assert_allclose(live, offline, rtol=0, atol=1e-15, equal_nan=True)
    assert image.placed + image.flyback == n and image.unplaced == 0 and not image.pending


def test_the_message_is_a_raw_image_whose_pixels_give_back_the_heights_top_line_first():
    s = scan()
    image = LiveRasterImage()
    image.set_geometry(geometry_of(s))
    rng = np.random.default_rng(1)
    height = 0.2 + rng.normal(0.0, 0.05, s.frame_samples)
    stream(image, s, 0, s.frame_samples, height)
    m = image.message("trace")
    assert (m["width"], m["height"], m["encoding"], m["step"]) == (16, 8, "32FC1", 64)
    values = np.frombuffer(base64.b64decode(m["data"]), dtype="<f4").reshape(8, 16)
    assert np.nanmin(values) == 0.0 and np.nanmax(values) == 1.0 and np.isfinite(values).all()
    back = m["height_min_um"] + values[::-1].astype(float) * (m["height_max_um"] - m["height_min_um"])
    span = m["height_max_um"] - m["height_min_um"]
    np.testing.assert_allclose(back, image.height_um("trace"), rtol=0, atol=1e-7 * span)
    assert m["last_sample"] == s.frame_samples - 1 and m["pixels_filled"] == 128
    assert m["timestamp"] == {"sec": 0, "nsec": int(round((s.frame_samples - 1) / FS * 1e9))}
    assert not image.changed


def test_height_whose_desired_x_is_gone_is_counted_unplaced_not_guessed():
    s = scan()
    image = LiveRasterImage(max_pending_blocks=2)
    image.set_geometry(geometry_of(s))
    history = SampleHistory(1 << 16)
    history.add(10 * BLOCK, s.fast.samples(10 * BLOCK, BLOCK))    # desired only from block 10 on
    for k in range(3):                                           # heights of blocks 0..2: never a desired x
        image.add_height(k * BLOCK, np.ones(BLOCK), FS, history.take, history.end)
    # Their desired x has passed (the stream is at block 11): placed at once, each sample counted.
    line = s.index(0, 3 * BLOCK).line
    assert image.placed == 0 and image.unplaced == int(np.count_nonzero(line >= 0))
    assert image.flyback == int(np.count_nonzero(line < 0)) and not image.pending
    # Height ahead of desired waits (up to max_pending_blocks), then is placed as far as known.
    for k in range(11, 14):
        image.add_height(k * BLOCK, np.ones(BLOCK), FS, history.take, history.end)
    assert len(image.pending) == 2


def test_a_new_raster_restarts_the_image_and_the_reasons_of_no_image():
    s = scan()
    image = LiveRasterImage()
    image.set_geometry(geometry_of(s))
    stream(image, s, 0, 2000, np.ones(2000))
    assert np.isfinite(image.height_um("trace")).any()
    image.set_geometry(geometry_of(scan(pixels_per_line=8)))
    assert image.height_um("trace").shape == (8, 8) and not np.isfinite(image.height_um("trace")).any()
    axis = RasterAxis(s, "raster_fast")
    freq = axis.cycles_per_period * FS / axis.period_samples
    with pytest.raises(ValueError, match="not a raster's fast axis"):
        raster_geometry("triangle", FS, 10.0, 6300, 1.0, 0.0, 8, 16)
    with pytest.raises(ValueError, match="image_lines 10 \\+ at least one flyback"):
        raster_geometry("raster_fast", FS, freq, axis.period_samples, 2.0, 0.0, 10, 16)
    with pytest.raises(ValueError, match="no period"):
        raster_geometry("raster_fast", FS, 0.0, 0, 2.0, 0.0, 8, 16)
    for absurd in (float("inf"), float("nan")):        # finite checks come before any arithmetic
        with pytest.raises(ValueError, match="no period"):
            raster_geometry("raster_fast", FS, absurd, axis.period_samples, 2.0, 0.0, 8, 16)
    with pytest.raises(ValueError, match="4096 x 4096 pixels is more than the view keeps"):
        raster_geometry("raster_fast", FS, freq, axis.period_samples, 2.0, 0.0, 4096, 4096)
    g = raster_geometry("raster_fast", FS, freq, axis.period_samples, 2.0, 0.5, 8, 16)
    assert (g.line_samples, g.frame_samples, g.x_low_um, g.x_high_um) == (400, 4000, -1.5, 2.5)


def test_height_before_the_geometry_waits_for_it():
    s = scan()
    image = LiveRasterImage()
    history = SampleHistory(1 << 16)
    history.add(0, s.fast.samples(0, 2 * BLOCK))
    for k in range(2):
        image.add_height(k * BLOCK, np.full(BLOCK, 0.5), FS, history.take, history.end)
    assert image.placed == 0 and len(image.pending) == 2     # no raster known yet: kept
    image.set_geometry(geometry_of(s))
    image.place_ready(history.take, history.end)
    assert image.placed + image.flyback == 2 * BLOCK and image.unplaced == 0 and not image.pending


def test_a_height_block_skipped_on_the_way_is_counted_as_a_gap():
    s = scan()
    image = LiveRasterImage()
    image.set_geometry(geometry_of(s))
    history = SampleHistory(1 << 16)
    history.add(0, s.fast.samples(0, 4 * BLOCK))
    for k in (0, 1, 3):                      # block 2 lost
        image.add_height(k * BLOCK, np.ones(BLOCK), FS, history.take, history.end)
    assert image.gap_samples == BLOCK


def test_one_long_block_across_a_frame_end_gives_the_image_of_block_by_block():
    s = scan()
    rng = np.random.default_rng(9)
    n = s.frame_samples + 1500
    height = rng.normal(0.0, 0.01, n)
    history = SampleHistory(1 << 16)
    history.add(0, s.fast.samples(0, n))
    whole, blocks = LiveRasterImage(), LiveRasterImage()
    for image in (whole, blocks):
        image.set_geometry(geometry_of(s))
    whole.add_height(0, height, FS, history.take, history.end)
    for a in range(0, n, BLOCK):
        blocks.add_height(a, height[a:a + BLOCK], FS, history.take, history.end)
    for direction in ("trace", "retrace"):
        np.testing.assert_allclose(whole.height_um(direction), blocks.height_um(direction), rtol=0, atol=1e-15,
                                   equal_nan=True)
    assert whole.placed == blocks.placed == n - 2 * 400
