"""Samples and the topography probe: heights at known points, edges, height maps from files, z loop, streaming."""

import math

import numpy as np
import pytest
from gwyfile.objects import GwyContainer, GwyDataField
from piezo_model.sample import Grating, HeightMap, Steps, TopographyProbe, make_sample

FS = 63000.0


def test_grating_heights_at_known_points():
    g = Grating(pitch_um=1.0, duty_cycle=0.5, depth_um=0.1, kind="pits", origin_um=0.0)
    # Pit centres on whole micrometres, 0.5 um wide; the surface between them at 0.
    x = np.array([0.0, 0.2, 0.3, 0.5, 1.0, -1.0, 1.0, 0.0])
    y = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.4, 0.26])
    np.testing.assert_array_equal(g.height_um(x, y), [-0.1, -0.1, 0.0, 0.0, -0.1, -0.1, 0.0, 0.0])
    p = Grating(pitch_um=(1.0, 2.0), depth_um=0.05, kind="pillars", origin_um=(0.5, 1.0))
    np.testing.assert_array_equal(p.height_um([0.5, 0.5, 0.5, 1.0], [1.0, 1.49, 1.51, 1.0]), [0.05, 0.05, 0.0, 0.0])
    assert g.levels_um == (-0.1, 0.0) and p.levels_um == (0.0, 0.05)


def test_height_is_vectorised_by_broadcasting():
    g = Grating()
    x = np.linspace(-2, 2, 7)
    y = np.linspace(-2, 2, 5)[:, None]
    h = g.height_um(x, y)
    assert h.shape == (5, 7)
    np.testing.assert_array_equal(h[3], g.height_um(x, np.full(7, y[3, 0])))


@pytest.mark.parametrize("kind", ["pits", "pillars"])
def test_edges_are_where_the_height_steps_with_their_polarity(kind):
    g = Grating(pitch_um=0.8, duty_cycle=0.3, depth_um=0.2, kind=kind, origin_um=(0.1, -0.2))
    for axis in ("x", "y"):
        pos, pol = g.edges_um(axis, -2.0, 2.0)
        a = 0 if axis == "x" else 1
        assert len(pos) == 10 and np.all(np.diff(pos) > 0) and np.all((pos > -2) & (pos < 2))
        # Along a line through a row of features (the other coordinate at a feature centre).
        other = np.full(len(pos), g.origin_um[1 - a])
        eps = 1e-6
        before = g.height_um(*((pos - eps, other) if axis == "x" else (other, pos - eps)))
        after = g.height_um(*((pos + eps, other) if axis == "x" else (other, pos + eps)))
        np.testing.assert_array_equal(np.sign(after - before), pol)
        assert np.all(np.abs(after - before) == pytest.approx(0.2))


def test_default_grating_puts_eight_edges_into_the_tube_range():
    pos, pol = Grating().edges_um("x", -2.0, 2.0)
    np.testing.assert_allclose(pos, [-1.75, -1.25, -0.75, -0.25, 0.25, 0.75, 1.25, 1.75])
    np.testing.assert_array_equal(pol, [1, -1, 1, -1, 1, -1, 1, -1])   # -2 lies in a pit: first edge rises


@pytest.mark.parametrize("kwargs", [dict(duty_cycle=0.0), dict(duty_cycle=1.0), dict(depth_um=0.0),
                                    dict(kind="holes"), dict(pitch_um=-1.0), dict(origin_um=math.nan)])
def test_grating_refuses_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        Grating(**kwargs)


def test_steps():
    s = Steps(step_height_um=0.02, terrace_width_um=0.5, axis="y", origin_um=0.1)
    np.testing.assert_allclose(s.height_um([5.0, 5.0, 5.0, 5.0], [0.09, 0.1, 0.61, -0.41]), [-0.02, 0.0, 0.02, -0.04])
    with pytest.raises(ValueError):
        Steps(axis="z")


def test_height_map_bilinear_between_centres_and_clamped_beyond():
    h = np.array([[0.0, 1.0, 2.0], [10.0, 11.0, 12.0]])     # rows y, columns x
    m = HeightMap(h, size_um=(3.0, 2.0), corner_um=(-1.0, 0.0))   # centres x -0.5, 0.5, 1.5; y 0.5, 1.5
    np.testing.assert_allclose(m.height_um([-0.5, 0.5, 1.5, 1.5], [0.5, 0.5, 0.5, 1.5]), [0.0, 1.0, 2.0, 12.0])
    np.testing.assert_allclose(m.height_um([0.0, 0.5, 1.0], [1.0, 1.0, 0.75]), [5.5, 6.0, 4.0])
    np.testing.assert_allclose(m.height_um([-5.0, 9.0, 0.5], [-3.0, 9.0, 7.0]), [0.0, 12.0, 11.0])


def test_height_map_from_npy_and_gwy(tmp_path):
    rng = np.random.default_rng(3)
    h = rng.normal(size=(4, 6)) * 0.01
    np.save(tmp_path / "map.npy", h)
    with pytest.raises(ValueError, match="size_um"):
        HeightMap.from_file(tmp_path / "map.npy")
    m = HeightMap.from_file(tmp_path / "map.npy", size_um=(3.0, 2.0))
    np.testing.assert_array_equal(m.heights_um, h)
    assert m.corner_um == (0.0, 0.0)
    c = GwyContainer()
    c["/0/data"] = GwyDataField(h * 1e-6, xreal=3e-6, yreal=2e-6, xoff=-1.5e-6, yoff=0.5e-6, si_unit_xy="m",
                                si_unit_z="m")
    c.tofile(str(tmp_path / "map.gwy"))
    g = HeightMap.from_file(tmp_path / "map.gwy")
    np.testing.assert_allclose(g.heights_um, h, rtol=1e-12)
    assert g.size_um == pytest.approx((3.0, 2.0)) and g.corner_um == pytest.approx((-1.5, 0.5))
    # The pixel (row 1, column 2) centre: x = -1.5 + 2.5 * 0.5, y = 0.5 + 1.5 * 0.5.
    assert g.height_um(-0.25, 1.25) == pytest.approx(h[1, 2])
    c["/0/data"]["si_unit_z"]["unitstr"] = "V"
    c.tofile(str(tmp_path / "volts.gwy"))
    with pytest.raises(ValueError, match="si_unit_z"):
        HeightMap.from_file(tmp_path / "volts.gwy")


def test_make_sample_by_name_and_its_refusals(tmp_path):
    assert isinstance(make_sample("grating", pitch_um=2.0), Grating)
    np.save(tmp_path / "m.npy", np.zeros((2, 2)))
    assert isinstance(make_sample("file", path=tmp_path / "m.npy", size_um=1.0), HeightMap)
    with pytest.raises(ValueError, match="unknown sample kind"):
        make_sample("wafer")
    with pytest.raises(ValueError, match="grating"):
        make_sample("grating", height=1.0)


def test_probe_stream_of_blocks_equals_one_long_array_bit_for_bit():
    g = Grating()
    n = 20000
    x = 2.0 * np.sin(np.arange(n) * 2 * np.pi * 75 / FS)
    y = np.linspace(-2, 2, n)
    kw = dict(z_noise_rms_um=0.001, z_bandwidth_hz=2000.0, sample_rate_hz=FS, seed=7)
    one = TopographyProbe(g, **kw).process(x, y)
    p = TopographyProbe(g, **kw)
    cuts = [1, 1024, 1025, 7000, 15000]
    parts = [p.process(a, b) for a, b in zip(np.split(x, cuts), np.split(y, cuts))]
    assert np.array_equal(np.concatenate(parts), one)
    p.reset()
    assert np.array_equal(p.process(x, y), one)


def test_z_loop_is_first_order_and_starts_engaged():
    bandwidth = 1000.0
    g = Grating(depth_um=0.1)
    probe = TopographyProbe(g, z_bandwidth_hz=bandwidth, sample_rate_hz=FS)
    # The tip sits in a pit (engaged there: no transient), then moves onto the surface.
    n = 2000
    x = np.where(np.arange(n) < 100, 0.0, 0.5)
    z = probe.process(x, np.zeros(n))
    np.testing.assert_allclose(z[:100], -0.1, rtol=1e-12)
    tau = 1 / (2 * math.pi * bandwidth)
    k = 100 + int(round(tau * FS))
    # First order: 1 - 1/e of the step after one time constant, 99.3 % after five.
    assert (z[k] + 0.1) / 0.1 == pytest.approx(1 - math.exp(-1), abs=0.01)
    assert (z[100 + int(5 * tau * FS)] + 0.1) / 0.1 > 0.99
    ideal = TopographyProbe(g).process(x, np.zeros(n))
    np.testing.assert_array_equal(ideal, g.height_um(x, 0.0))


def test_z_noise_rms_and_refusals():
    z = TopographyProbe(Grating(), z_noise_rms_um=0.002, seed=1).process(np.zeros(50000), np.full(50000, 0.5))
    assert np.sqrt(np.mean(z**2)) == pytest.approx(0.002, rel=0.03)
    with pytest.raises(ValueError):
        TopographyProbe(Grating(), z_bandwidth_hz=100.0)          # no sample rate
    with pytest.raises(ValueError):
        TopographyProbe(Grating(), z_bandwidth_hz=40000.0, sample_rate_hz=FS)
    with pytest.raises(ValueError):
        TopographyProbe(Grating(), z_noise_rms_um=-1.0)
    with pytest.raises(ValueError):
        TopographyProbe(Grating()).process(np.zeros(3), np.zeros(4))


def test_cross_coupling_reads_the_sample_where_the_coupled_tip_is_and_zero_is_none():
    g = Grating()                                   # 1 um pitch, 50 %, pits of 100 nm centred on whole um
    # On the x axis at the pit (1, 0): uncoupled the tip is in it; with c_xy = 0.3 it is at y = 0.3, on the surface.
    assert TopographyProbe(g).process(np.array([1.0]), np.array([0.0]))[0] == pytest.approx(-0.1)
    assert TopographyProbe(g, coupling_x_to_y=0.3).process(np.array([1.0]), np.array([0.0]))[0] == 0.0
    # y = 1 moves the tip by c_yx = -0.3 to x = 0.7, out of the pit (0.75..1.25) at x = 1 ... and back in at 1.3.
    assert TopographyProbe(g, coupling_y_to_x=-0.3).process(np.array([1.0, 1.3]), np.array([1.0, 1.0])).tolist() \
        == [0.0, pytest.approx(-0.1)]
    n = 5000
    x = 2.0 * np.sin(np.arange(n) * 2 * np.pi * 75 / FS)
    y = np.linspace(-2, 2, n)
    z = TopographyProbe(g, coupling_x_to_y=0.02, coupling_y_to_x=-0.01).process(x, y)
    assert np.array_equal(z, g.height_um(x - 0.01 * y, y + 0.02 * x))
    assert np.count_nonzero(z != g.height_um(x, y)) > 20
    assert np.array_equal(TopographyProbe(g, coupling_x_to_y=0.0).process(x, y), g.height_um(x, y))
    for bad in (0.6, -0.51, math.nan, math.inf):
        with pytest.raises(ValueError, match="coupling_x_to_y"):
            TopographyProbe(g, coupling_x_to_y=bad)
