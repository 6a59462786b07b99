"""StreamingInverse: the two-sided FIR of piezo_model.inverse applied block by block (overlap-save)."""

from types import SimpleNamespace

import numpy as np
import pytest
from piezo_feedforward.stream import StreamingInverse
from piezo_feedforward.trajectories import FilteredTriangle
from piezo_model.builders.feedforward import shipped_model_firs
from piezo_model.inverse import periodic_inverse
from piezo_model.lti import load_model

FS_HZ = 63000.0
TABLES = ["table1_voltage", "table2_charge"]


@pytest.fixture(scope="module", params=TABLES)
def model(request):
    return load_model(request.param)


@pytest.fixture(scope="module")
def firs():
    """InverseFIR per (table, mode), designed once."""
    return shipped_model_firs(FS_HZ, input_weight_r=1e-4)


def _stream_all(fir, x, sizes):
    s = StreamingInverse(fir)
    out, pos, first = [], 0, None
    for n in sizes:
        chunk = s.push(x[pos:pos + n])
        if len(chunk):
            assert s.first_output_sample == (0 if first is None else first + sum(map(len, out)))
            first = s.first_output_sample if first is None else first
            out.append(chunk)
        pos += n
    assert pos == len(x)
    return np.concatenate(out), s


@pytest.mark.parametrize("name", TABLES)
@pytest.mark.parametrize("mode", ["exact_inverse", "optimal_inverse"])
@pytest.mark.parametrize("f_hz", [75.0, 200.0])
def test_streamed_equals_fft_reference(firs, name, mode, f_hz):
    fir = firs[name, mode]
    m = load_model(name)
    tri = FilteredTriangle(f_hz)
    p = tri.period_samples
    kw = {"input_weight_r": 1e-4} if mode == "optimal_inverse" else {}
    u_ref = periodic_inverse(m, tri.one_period(), FS_HZ, mode=fir.mode, **kw)
    n_in = fir.n_taps + 4 * p + 2048
    s = StreamingInverse(fir)
    u = np.concatenate([s.push(tri.samples(n0, 1024)) for n0 in range(0, n_in, 1024)])
    n = np.arange(len(u))
    steady = n >= fir.tail_samples          # past the held start-up
    assert np.count_nonzero(steady) >= p
    err = np.max(np.abs(u[steady] - u_ref[n[steady] % p]))
    assert err <= 1e-6 * np.max(np.abs(u_ref))
    # Aligned: output n covers input index n, output complete only up to input - preview.
    assert s.next_output_sample <= s.next_input_sample - fir.preview_samples


def test_streaming_block_sizes_do_not_matter(firs):
    fir = firs["table1_voltage", "optimal_inverse"]
    x = FilteredTriangle(200.0).samples(0, 60000) + 0.01 * np.random.default_rng(5).normal(size=60000)
    whole, _ = _stream_all(fir, x, [len(x)])
    rng = np.random.default_rng(7)
    sizes = []
    while sum(sizes) < len(x):
        sizes.append(int(min(rng.choice([0, 1, 7, 333, 1024, 5000, 17000]), len(x) - sum(sizes))))
    pieces, _ = _stream_all(fir, x, sizes)
    assert np.array_equal(pieces, whole)
    assert len(whole) == ((len(x) - fir.preview_samples) // 1024) * 1024


def test_streaming_hold_and_reset(firs):
    fir = firs["table2_charge", "exact_inverse"]
    s = StreamingInverse(fir, segment_samples=512, start_sample=1000)
    assert len(s.push(np.full(fir.preview_samples + 100, 0.7))) == 0   # not yet a whole segment
    out = s.push(np.full(1000, 0.7))
    assert s.first_output_sample == 1000
    # Held start: a constant input gives the constant DC response from the first sample on.
    assert np.allclose(out, 0.7 * np.sum(fir.taps), rtol=1e-12)
    assert np.sum(fir.taps) == pytest.approx(1 / load_model("table2_charge").dc_gain(), rel=1e-6)
    s.reset(0)
    assert s.next_output_sample == 0 and s.next_input_sample == 0
    with pytest.raises(ValueError, match="non-finite"):
        s.push([np.nan])


def test_dc_gain_mode(model, firs):
    y = FilteredTriangle(75.0, offset_um=0.3).one_period()
    u = periodic_inverse(model, y, FS_HZ, mode="dc_gain")
    assert np.allclose(u, y / model.dc_gain(), rtol=1e-13, atol=1e-15)
    fir = firs[model.name, "dc_gain"]
    assert fir.preview_samples == 0 and fir.tail_samples == 0
    assert fir.taps[0] == pytest.approx(1 / model.dc_gain(), rel=1e-12)
    s = StreamingInverse(fir)
    x = FilteredTriangle(75.0).samples(0, 4096)
    assert np.allclose(s.push(x), x / model.dc_gain(), rtol=1e-12, atol=1e-13)



@pytest.mark.parametrize("segment", [1, 7, 37, 64])
def test_partitioned_streaming_equals_direct_convolution(segment):
    # Any taps, any segment size (one partition, many, segment > taps), any push sizes:
    # u[n] = sum_k h[k] y_d[n + preview - k] with y_d held at its first value before the start.
    rng = np.random.default_rng(segment)
    preview, tail = 20, 16
    fir = SimpleNamespace(taps=rng.standard_normal(preview + tail + 1), preview_samples=preview, tail_samples=tail)
    y = rng.standard_normal(1500)
    s = StreamingInverse(fir, segment_samples=segment, start_sample=0)
    out, pos = [], 0
    for n in rng.integers(1, 90, size=400):
        out.append(s.push(y[pos:pos + n]))
        pos += n
        if pos >= len(y):
            break
    got = np.concatenate(out)
    ref = np.convolve(np.r_[np.full(tail, y[0]), y], fir.taps, mode="valid")
    assert len(got) == (len(ref) // segment) * segment and len(got) > 1000
    np.testing.assert_allclose(got, ref[:len(got)], rtol=0, atol=1e-12)
    assert s.next_output_sample == len(got)
