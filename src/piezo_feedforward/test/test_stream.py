"""FeedforwardStream: the feedforward node's core (NaN hold, run-time switch, restart)."""

import numpy as np
import pytest
from piezo_feedforward.stream import FeedforwardStream, StreamingInverse
from piezo_feedforward.trajectories import make_trajectory
from piezo_model.builders.feedforward import feedforward_design_from_params as design
from piezo_model.inverse import periodic_inverse

FS = 63000.0
P = 840  # 75 Hz


def params(**kw):
    base = dict(mode="optimal_inverse", model_file="table1_voltage", sample_rate_hz=FS, error_weight_q=1.0,
                input_weight_r=1e-4, r_corner_hz=0.0, r_order=2, preview_samples=-1, tail_samples=-1)
    base.update(kw)
    return base


def run(stream, y, block=1024, switch_at=None, new_fir=None):
    firsts, outs = [], []
    for k in range(0, len(y), block):
        if switch_at is not None and k == switch_at:
            stream.switch(new_fir)
        first, u = stream.push(y[k:k + block])
        if len(u):
            firsts.append(first)
            outs.append(u)
    return firsts, np.concatenate(outs)


@pytest.fixture(scope="module")
def triangle():
    return make_trajectory("triangle", frequency_hz=75.0, sample_rate_hz=FS).samples(0, P * 100)


def test_without_switch_equals_streaming_inverse_and_outputs_are_contiguous(triangle):
    fir, _ = design(params())
    firsts, u = run(FeedforwardStream(fir, 1024, 0), triangle)
    assert firsts == list(range(0, 1024 * len(firsts), 1024))
    ref = StreamingInverse(fir, 1024, 0)
    expected = np.concatenate([ref.push(triangle[k:k + 1024]) for k in range(0, len(triangle), 1024)])
    assert np.array_equal(u, expected[:len(u)])


def test_switch_is_steady_and_adds_no_step(triangle):
    dc, _ = design(params(mode="dc_gain"))
    opt, model = design(params())
    firsts, u = run(FeedforwardStream(dc, 1024, 0, crossfade_samples=630), triangle, switch_at=1024 * 30,
                    new_fir=opt)
    ref = periodic_inverse(model, triangle[:P], FS, mode="optimal_inverse", input_weight_r=1e-4)
    # Contiguous through the switch (the new filter's longer preview only delays output).
    assert firsts == list(range(0, 1024 * len(firsts), 1024))
    # Steady state of the new filter soon after the fade: equals the FFT reference.
    k0 = P * 60
    assert np.max(np.abs(u[k0:k0 + P] - ref)) < 1e-6 * np.max(np.abs(ref))
    # No step larger than either filter's own steady-state step.
    own = max(np.max(np.abs(np.diff(ref))), np.max(np.abs(np.diff(triangle / model.dc_gain()))))
    assert np.max(np.abs(np.diff(u))) <= own * 1.05


def test_nonfinite_input_is_held_and_counted():
    fir, _ = design(params(mode="dc_gain"))
    s = FeedforwardStream(fir, 4, 0)
    _, u = s.push(np.array([1.0, np.nan, np.inf, 2.0, -np.inf, 3.0, np.nan, np.nan]))
    g0 = fir.taps[0]
    np.testing.assert_allclose(u / g0, [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 3.0])
    assert s.nonfinite_replaced == 5 and np.all(np.isfinite(u))


def test_restart_resumes_at_the_new_index():
    fir, _ = design(params(mode="dc_gain"))
    s = FeedforwardStream(fir, 8, 0)
    assert s.push(np.ones(16))[0] == 0
    s.restart(1000)
    first, u = s.push(np.ones(8))
    assert first == 1000 and len(u) == 8 and s.next_input_sample == 1008


@pytest.mark.parametrize("bad,match", [({"mode": "bogus"}, "mode must be one of"),
                                       ({"model_file": "nope"}, "no such file")])
def test_design_refuses_bad_parameters_with_a_reason(bad, match):
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        design(params(**bad))


def test_history_keeps_the_last_samples_as_concatenate_and_trim_would():
    # The reference: concatenate every block, keep the last `keep` (the bound may change per block).
    from piezo_feedforward.stream import _History

    rng = np.random.default_rng(7)
    hist, ref = _History(), np.zeros(0)
    for _ in range(400):
        block = rng.standard_normal(int(rng.integers(1, 900)))
        keep = int(rng.choice([300, 1000, 2500]))
        hist.append(block, keep)
        ref = np.concatenate([ref, block])
        if len(ref) > keep:
            ref = ref[-keep:]
        assert len(hist) == len(ref)
        assert np.array_equal(hist.view(), ref)
