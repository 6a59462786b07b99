"""The generator's raster kinds: x plays a RasterScan's fast axis, y its slow axis, sample for sample."""

import numpy as np
import pytest
from piezo_feedforward.feedforward import FeedforwardCore
from piezo_feedforward.generator import GeneratorCore, build_trajectory
from piezo_feedforward.raster import FAST_SHAPES, RASTER_KINDS, SLOW_SHAPES, RasterScan
from piezo_model.limits import DriveLimits
from piezo_model.parameters import TRAJECTORY_KINDS, defaults, spec, validate

FS = 63000.0
BLOCK = 1024
# x: 4 um about 0.5 um; y: 2 um about -1 um (each generator knows only its own axis's).
AXES = {"raster_fast": dict(raster_scan_size_um=4.0, raster_offset_um=0.5),
        "raster_slow": dict(raster_scan_size_um=2.0, raster_offset_um=-1.0)}


def params(kind, **raster):
    p = defaults("trajectory_generator")
    p.update(trajectory=kind, raster_lines=8, raster_pixels_per_line=32, raster_line_rate_hz=75.0,
             raster_flyback_lines=2, **AXES[kind])
    p.update(raster)
    return p


def scan_of(p) -> RasterScan:
    """The two-axis RasterScan the same raster_* values describe (x's size and offset, y's)."""
    return RasterScan(lines=p["raster_lines"], pixels_per_line=p["raster_pixels_per_line"],
                      line_rate_hz=p["raster_line_rate_hz"], scan_size_um=(4.0, 2.0), offset_um=(0.5, -1.0),
                      fast_shape=p["raster_fast_shape"], slow_shape=p["raster_slow_shape"],
                      step_fraction=p["raster_step_fraction"], flyback_lines=p["raster_flyback_lines"],
                      harmonics=p["harmonics"], sample_rate_hz=p["sample_rate_hz"])


@pytest.mark.parametrize("fast,slow", [("smoothed", "staircase"), ("triangle", "ramp")])
def test_two_generators_play_the_scans_two_axes_bit_for_bit_across_a_frame_boundary(fast, slow):
    shapes = dict(raster_fast_shape=fast, raster_slow_shape=slow)
    scan = scan_of(params("raster_fast", **shapes))
    frame = scan.frame_samples
    assert frame == 840 * (8 + 2)
    start = 3 * frame - 5 * BLOCK + 17          # off the block grid, five blocks before frame 3
    gens = {k: GeneratorCore(params(k, **shapes), start) for k in RASTER_KINDS}
    blocks = {k: [g.next_block() for _ in range(12)] for k, g in gens.items()}
    firsts = {k: [b[0] for b in bl] for k, bl in blocks.items()}
    assert firsts["raster_fast"] == firsts["raster_slow"] == [start + i * BLOCK for i in range(12)]
    x = np.concatenate([b[1] for b in blocks["raster_fast"]])
    y = np.concatenate([b[1] for b in blocks["raster_slow"]])
    want_x, want_y = scan.samples(start, 12 * BLOCK)
    np.testing.assert_array_equal(x, want_x)
    np.testing.assert_array_equal(y, want_y)
    # Blocks of the stream are one long array of the trajectory, and the next frame is this one.
    for k, got in (("raster_fast", x), ("raster_slow", y)):
        t = gens[k].trajectory
        np.testing.assert_array_equal(got, t.samples(start, 12 * BLOCK))
        np.testing.assert_array_equal(t.samples(start + frame, 12 * BLOCK), got)
    # Known pixels, from the raster's geometry alone: line j starts at the left edge (0.5 - 2) and turns at
    # the right edge (0.5 + 2) half a line later; there y holds row j, -2 + (j + 1/2) 2 / 8 (staircase), or
    # crosses it (ramp: row j's centre at the middle of line j).
    s0 = 3 * frame - start                       # frame 3 begins at this index of the arrays
    dy = 2.0 / 8
    for j in range(4):
        line = s0 + j * 840
        assert x[line] == pytest.approx(-1.5, abs=1e-12) and x[line + 420] == pytest.approx(2.5, abs=1e-12)
        assert y[line + 420] == pytest.approx(-2.0 + (j + 0.5) * dy, abs=1e-12)
    ix = scan.index(3 * frame + 420, 1)
    assert (ix.line[0], ix.pixel[0], ix.retrace[0]) == (0, 31, True)   # the turn: the last pixel, retrace begins


def test_each_axis_announces_the_frame_as_its_period():
    for kind, freq in (("raster_fast", 75.0), ("raster_slow", 75.0 / 10)):
        d = GeneratorCore(params(kind), 5 * BLOCK).describe()
        assert (d.kind, d.period_samples, d.first_sample) == (kind, 8400, 5 * BLOCK)
        assert d.frequency_hz == pytest.approx(freq, rel=1e-12)
        assert (d.amplitude_um, d.offset_um) == ((2.0, 0.5) if kind == "raster_fast" else (1.0, -1.0))
        # The consumers' cycles per period, round(P f / fs): every line on x, one frame on y.
        assert round(d.period_samples * d.frequency_hz / FS) == (10 if kind == "raster_fast" else 1)


@pytest.mark.parametrize("changes,reason", [
    (dict(raster_line_rate_hz=11.0), "raster_line_rate_hz 11.0 Hz gives 5727.27 samples per line at 63000.0 Hz"),
    (dict(raster_line_rate_hz=63000 / 842 * 2, raster_fast_shape="smoothed"), "421 samples per line"),
    (dict(sample_rate_hz=62500.0), "raster_line_rate_hz 75.0 Hz gives 833.333 samples per line at 62500.0 Hz"),
    (dict(raster_pixels_per_line=512), "lower raster_pixels_per_line or raster_line_rate_hz"),
])
def test_an_invalid_raster_is_refused_by_both_axes_with_the_reason(changes, reason):
    for kind in RASTER_KINDS:
        with pytest.raises(ValueError, match=f"trajectory '{kind}': .*") as err:
            build_trajectory(params(kind, **changes))
        assert reason in str(err.value), str(err.value)
        # At run time too: refused, and nothing changes.
        core = GeneratorCore(params(kind), 0)
        before = core.next_block()[1]
        with pytest.raises(ValueError, match="samples per line|more than a pixel"):
            core.change(changes)
        assert core.params["raster_line_rate_hz"] == 75.0 and core.describe().period_samples == 8400
        np.testing.assert_array_equal(core.trajectory.samples(0, BLOCK), before)


def test_the_tables_rows_match_the_raster():
    assert set(RASTER_KINDS) <= set(TRAJECTORY_KINDS)
    assert spec("trajectory_generator", "raster_fast_shape").choices == FAST_SHAPES
    assert spec("trajectory_generator", "raster_slow_shape").choices == SLOW_SHAPES
    assert "must be one of" in validate("trajectory_generator", "raster_fast_shape", "sine")
    assert "outside" in validate("trajectory_generator", "raster_lines", 1)
    # The defaults describe a raster both axes accept.
    for kind in RASTER_KINDS:
        p = defaults("trajectory_generator")
        p["trajectory"] = kind
        assert build_trajectory(p).period_samples == 6300 * (128 + 8)


def test_the_feedforward_takes_a_frame_long_period():
    """128 lines at 75 Hz: a frame of 114,240 samples. FIR modes ignore the period; the iterative one waits a frame."""
    p = defaults("trajectory_generator")
    p.update(trajectory="raster_fast", raster_line_rate_hz=75.0, raster_fast_shape="smoothed")
    gen = GeneratorCore(p, 0)
    frame = gen.describe().period_samples
    assert frame == 840 * 136
    blocks = [gen.next_block() for _ in range(frame // BLOCK + 3)]
    # Block at which the first output comes: the FIR's within its preview (< a block), the iterative
    # mode's once the whole first frame, its period, is in.
    for mode, first_out_at in (("optimal_inverse", 2), ("iterative", frame // BLOCK + 1)):
        fp = defaults("feedforward")
        fp["mode"] = mode
        core = FeedforwardCore(fp)
        core.set_trajectory(frame, 0)
        core.set_drive_limits(DriveLimits("voltage", 20.0, input_range_v=10.0))
        outs, got_first = [], None
        for k, (first, y) in enumerate(blocks):
            out, _ = core.push_desired(first, y, FS)
            if out and got_first is None:
                got_first = k + 1
            outs += out
        assert got_first == first_out_at, mode
        firsts = [o[0] for o in outs]
        assert firsts == sorted(firsts) and all(np.all(np.isfinite(o[1])) for o in outs)
        if mode == "iterative":   # the held frame comes out whole, in order, from sample 0
            assert firsts[0] == 0 and sum(len(o[1]) for o in outs) == len(blocks) * BLOCK
