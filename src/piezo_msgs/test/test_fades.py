"""The one raised-cosine cross-fade of piezo_waveform."""

import numpy as np
from piezo_waveform.fades import crossfade, fade_weight


def test_fade_weight_convention():
    w = fade_weight(np.arange(-2, 7), 4)
    # 0 before, strictly between 0 and 1 for the L samples of the fade, exactly 1 from k = L on.
    assert list(w[:2]) == [0.0, 0.0] and np.all((w[2:6] > 0) & (w[2:6] < 1)) and list(w[6:]) == [1.0, 1.0, 1.0]
    np.testing.assert_allclose(w[2:6], 0.5 * (1 - np.cos(np.pi * np.arange(1, 5) / 5)), rtol=0, atol=1e-15)
    assert np.all(np.diff(w) >= 0)


def test_crossfade_spans_blocks_and_bounds_the_step():
    rng = np.random.default_rng(2)
    old, new = rng.normal(size=3000), rng.normal(size=3000)
    whole = crossfade(old, new)
    assert abs(whole[0] - old[0]) < 1e-5 * 3 and abs(whole[-1] - new[-1]) < 1e-5 * 3
    parts = np.concatenate([crossfade(old[i:i + 1000], new[i:i + 1000], fade_position=i, fade_length=3000)
                            for i in range(0, 3000, 1000)])
    assert np.array_equal(parts, whole)
    after = crossfade(old[:10], new[:10], fade_position=3000, fade_length=3000)
    assert np.array_equal(after, new[:10])
    before = crossfade(old[:10], new[:10], fade_position=-20, fade_length=3000)
    assert np.array_equal(before, old[:10])
    # Constant old and new: the step is bounded by |new - old| sin(pi / (2 (L + 1))).
    f = crossfade(np.zeros(100), np.ones(100))
    assert np.max(np.diff(np.concatenate([[0.0], f, [1.0]]))) <= np.sin(np.pi / 202) + 1e-15
