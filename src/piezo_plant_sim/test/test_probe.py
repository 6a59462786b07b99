"""ProbeSimCore and AxisPairer, without ROS: known heights at known indices, pairing, reported losses.

Also tube_sim's ground truth (TubeSimCore.simulate_with_truth): the measured position is what it was
(Plant.process bit for bit), the true one is the same signal before the sensor.
"""

import numpy as np
import pytest
from piezo_model.builders.plant import plant_from_params
from piezo_model.parameters import defaults, validate_all
from piezo_model.sample import Grating, TopographyProbe
from piezo_plant_sim.core import TubeSimCore
from piezo_plant_sim.probe import AxisPairer, ProbeSimCore, parameter_problems

FS = 63000.0


def probe_core(**kw):
    events = []
    params = {**defaults("probe_sim"), **kw}
    assert validate_all("probe_sim", params) == []
    return ProbeSimCore(params, lambda *e: events.append(e)), events


def feed(core, axis, first, samples, rate=FS, quantity="position", unit="um"):
    return core.accept(axis, first, samples, rate, quantity, unit)


def joined(blocks):
    """(first, samples) blocks -> (indices, samples), asserting each block starts where the last ended or later."""
    idx, val = [], []
    for first, z in blocks:
        assert not idx or first >= idx[-1][-1] + 1, (first, idx[-1][-1])
        idx.append(np.arange(first, first + len(z)))
        val.append(z)
    return np.concatenate(idx), np.concatenate(val)


def ramp_x(n):
    # Dyadic steps, exact in binary: x[256] = -0.75 is exactly a pit's edge of the default grating.
    return -1.0 + np.arange(n) / 1024.0


def test_default_grating_gives_the_known_height_at_the_known_index():
    core, events = probe_core()           # 1 um pitch, 50 % duty, 100 nm pits centred on whole um
    x = ramp_x(2048)
    y = np.where(np.arange(2048) < 1000, 0.0, 0.3)   # inside the row of pits, then between rows
    out = feed(core, "x", 0, x) + feed(core, "y", 0, y)
    idx, z = joined(out)
    assert idx.tolist() == list(range(2048))
    # The pit centred on (-1, 0) spans x in (-1.25, -0.75): x[255] is inside, x[256] = -0.75 on its edge.
    assert z[0] == -0.1 and z[255] == -0.1 and z[256] == 0.0
    # The pit centred on (0, 0) spans x in (-0.25, 0.25): from index 768 (x = -0.25) + 1 to 1279.
    assert z[769] == -0.1 and z[768] == 0.0 and z[999] == -0.1
    # From index 1000 y = 0.3, between the rows of pits: flat whatever x is.
    assert np.all(z[1000:] == 0.0)
    assert [e for e in events if e[2] > 0] == []


def test_a_height_comes_out_only_when_both_axes_have_the_sample():
    core, _ = probe_core()
    x, y = ramp_x(3000), np.zeros(3000)
    assert feed(core, "x", 0, x[:2000]) == []
    assert core.pending_samples == {"x": 2000, "y": 0}
    out = feed(core, "y", 0, y[:1500])
    assert [(f, len(z)) for f, z in out] == [(0, 1500)]
    assert core.pending_samples == {"x": 500, "y": 0}
    out = feed(core, "y", 1500, y[1500:])
    assert [(f, len(z)) for f, z in out] == [(1500, 500)]
    assert core.pending_samples == {"x": 0, "y": 1000}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_streams_cut_anywhere_give_the_one_long_array_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    n = 20000
    t = np.arange(n) / FS
    x = 1.7 * np.sin(2 * np.pi * 75 * t)              # fast axis: many edges
    y = -1.5 + 3.0 * t / t[-1]                          # slow axis: across the rows
    params = dict(z_loop_bandwidth_hz=2000.0, z_noise_rms_nm=0.3, seed=7)
    core, events = probe_core(**params)
    ref = TopographyProbe(Grating(1.0, 0.5, 0.1, "pits"), z_noise_rms_um=0.3e-3, z_bandwidth_hz=2000.0,
                          sample_rate_hz=FS, seed=7).process(x, y)

    def cuts():
        edges = np.sort(rng.choice(np.arange(1, n), size=int(rng.integers(5, 40)), replace=False))
        return list(zip(np.r_[0, edges], np.r_[edges, n]))

    # Blocks of the two axes, cut at different places, arriving interleaved at random.
    queue = [("x", a, b) for a, b in cuts()] + [("y", a, b) for a, b in cuts()]
    order = {"x": [q for q in queue if q[0] == "x"], "y": [q for q in queue if q[0] == "y"]}
    out = []
    while order["x"] or order["y"]:
        axis = rng.choice([a for a in ("x", "y") if order[a]])
        _, a, b = order[axis].pop(0)
        out += feed(core, axis, a, (x if axis == "x" else y)[a:b])
    idx, z = joined(out)
    assert idx.tolist() == list(range(n))
    assert np.array_equal(z, ref)
    assert [e for e in events if e[2] > 0] == []


def test_a_block_one_axis_never_sends_is_reported_with_its_range_and_nothing_else_is_lost():
    core, events = probe_core(z_loop_bandwidth_hz=3000.0)
    n, b = 6000, 1000
    x, y = 1.6 * np.sin(2 * np.pi * 40 * np.arange(n) / FS), np.linspace(-1, 1, n)
    out = []
    for k in range(0, n, b):
        out += feed(core, "x", k, x[k:k + b])
        if k != 2000:                                  # y's block 2000..2999 is lost
            out += feed(core, "y", k, y[k:k + b])
    idx, z = joined(out)
    keep = np.r_[0:2000, 3000:n]
    assert idx.tolist() == keep.tolist()
    ref = TopographyProbe(Grating(1.0, 0.5, 0.1, "pits"), z_bandwidth_hz=3000.0, sample_rate_hz=FS,
                          seed=2).process(x[keep], y[keep])
    assert np.array_equal(z, ref)
    unpaired = [e for e in events if e[0] == "x_unpaired"]
    assert [(e[3]) for e in unpaired] == [1000]
    assert "x samples 2000..2999 (1000) dropped unpaired: y never sent them" in unpaired[0][1]
    gap = [e for e in events if e[0] == "y_gap"]
    assert len(gap) == 1 and "samples 2000..2999 never arrived" in gap[0][1]
    assert [e[3] for e in events if e[0] == "y_missing_samples"] == [1000]


def test_an_axis_that_stops_is_reported_once_the_other_has_waited_too_long():
    core, events = probe_core(max_unpaired_samples=2500)
    x = ramp_x(5000)
    feed(core, "y", 0, np.zeros(1000))
    out = []
    for k in range(0, 5000, 1000):
        out += feed(core, "x", k, x[k:k + 1000])
    assert [(f, len(z)) for f, z in out] == [(0, 1000)]
    # 4000 unpaired x samples, 2500 kept: the oldest dropped as each block passes the limit.
    assert core.pending_samples == {"x": 2500, "y": 0}
    dropped = [e for e in events if e[0] == "x_unpaired"]
    assert [e[1].split(" dropped")[0] for e in dropped] == ["x samples 1000..1499 (500)",
                                                             "x samples 1500..1999 (500)", "x samples 2000..2499 (500)"]
    assert "max_unpaired_samples=2500" in dropped[0][1]
    # y comes back at 2500: paired from there, nothing more lost.
    out = feed(core, "y", 2500, np.zeros(2500))
    assert [(f, len(z)) for f, z in out] == [(2500, 2500)]
    assert sum(e[3] for e in events if e[0] == "x_unpaired") == 1500


def test_a_restart_of_both_axes_pairs_the_new_streams_only():
    core, events = probe_core()
    x, y = ramp_x(2048), np.zeros(2048)
    first = 200000                                     # far ahead: going back to 0 later is a restart
    feed(core, "x", first, x[:1000])
    feed(core, "y", first, y[:500])
    out = feed(core, "x", 0, x[1000:2000])            # x restarts; y's old 500 waiting samples
    assert out == []
    out = feed(core, "y", first + 500, y[500:1000])   # y still on its old stream: never pairs with new x
    assert out == []
    out = feed(core, "y", 0, y[1000:2000])            # y restarts too
    assert [(f, len(z)) for f, z in out] == [(0, 1000)]
    assert np.array_equal(out[0][1], Grating().height_um(x[1000:2000], 0.0))
    assert {e[0] for e in events} >= {"x_restart", "y_restart", "x_unpaired", "y_unpaired"}


def test_bad_blocks_are_refused_or_repaired_and_reported_and_no_valid_sample_is_lost():
    core, events = probe_core()
    x, y = ramp_x(3000), np.zeros(3000)
    assert feed(core, "x", 0, x[:1000], unit="mm") == []
    assert feed(core, "x", 0, x[:1000], quantity="voltage", unit="V") == []
    assert feed(core, "y", 0, y[:1000], rate=50000.0) == []
    bad = x[1000:2000].copy()
    bad[[0, 10]] = [np.nan, np.inf]
    out = feed(core, "x", 0, x[:1000]) + feed(core, "x", 1000, bad) + feed(core, "x", 2000, x[2000:])
    out += feed(core, "y", 0, y)
    idx, z = joined(out)
    assert idx.tolist() == list(range(3000))
    held = x.copy()
    held[1000] = x[999]
    held[1010] = held[1009]
    assert np.array_equal(z, Grating().height_um(held, y))
    kinds = {e[0]: e for e in events}
    assert kinds["x_bad_kind"][2] > 0 and kinds["y_bad_rate"][2] > 0
    assert kinds["x_nonfinite"][3] == 2
    assert "x_unpaired" not in kinds and "y_unpaired" not in kinds


def test_sample_kinds_and_parameter_problems(tmp_path):
    steps, _ = probe_core(sample="steps", pitch_um=0.5, depth_nm=20.0)
    (_, z), = feed(steps, "x", 0, np.array([-0.1, 0.1, 0.6, 1.1])) + feed(steps, "y", 0, np.zeros(4))
    assert np.allclose(z, [-0.02, 0.0, 0.02, 0.04], rtol=0, atol=1e-15)
    pillars, _ = probe_core(feature="pillars", depth_nm=50.0)
    (_, z), = feed(pillars, "x", 0, np.array([0.0, 0.5])) + feed(pillars, "y", 0, np.zeros(2))
    assert z.tolist() == [0.05, 0.0]
    heights = np.arange(12.0).reshape(3, 4) * 1e-3
    np.save(tmp_path / "map.npy", heights)
    base = defaults("probe_sim")
    assert parameter_problems({**base, "sample": "file"}) == ["sample 'file' needs height_map_file"]
    assert "holds no size" in parameter_problems({**base, "sample": "file",
                                                  "height_map_file": str(tmp_path / "map.npy")})[0]
    assert "does not exist" in parameter_problems({**base, "sample": "file", "height_map_file": "/no/such.npy"})[0]
    assert "Nyquist" in parameter_problems({**base, "z_loop_bandwidth_hz": FS / 2})[0]
    with pytest.raises(ValueError, match="Nyquist"):
        probe_core(z_loop_bandwidth_hz=40000.0)
    mapped, _ = probe_core(sample="file", height_map_file=str(tmp_path / "map.npy"), height_map_size_um=4.0)
    # 4 um x 4 um over 4 columns, 3 rows: pixel (row 1, column 2) is centred at (2.5, 2.0).
    (_, z), = feed(mapped, "x", 0, np.array([2.5])) + feed(mapped, "y", 0, np.array([2.0]))
    assert z.tolist() == [heights[1, 2]]


def test_axis_pairer_merges_consecutive_pairs_into_one_run():
    pairer = AxisPairer(100)
    assert pairer.push("x", 10, np.arange(5.0)) == []
    runs = pairer.push("y", 10, np.arange(2.0)) + pairer.push("y", 12, np.arange(3.0))
    assert [(f, x.tolist(), y.tolist()) for f, x, y in runs] == [(10, [0.0, 1.0], [0.0, 1.0]),
                                                                  (12, [2.0, 3.0, 4.0], [0.0, 1.0, 2.0])]
    # Pieces queued by separate blocks of x, completed by one block of y: one run.
    for first in (15, 17, 19):
        pairer.push("x", first, np.full(2, float(first)))
    (run,) = pairer.push("y", 15, np.arange(6.0))
    assert run[0] == 15 and run[1].tolist() == [15.0, 15.0, 17.0, 17.0, 19.0, 19.0]
    assert run[2].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


# ----------------------------------------------------------------------------- tube_sim's ground truth

def tube_params(**kw):
    return {**defaults("tube_sim"), **kw}


def test_the_measured_position_is_unchanged_and_the_true_one_is_it_before_the_sensor():
    u = 40 * np.sin(2 * np.pi * 25 * np.arange(8192) / FS)
    params = tube_params()                                 # hysteresis, 0.02 um noise, 16-bit ADC
    core = TubeSimCore(params)
    core.accept(0, u, FS, "voltage", "V")
    pairs = [core.simulate_with_truth(b) for b in np.split(u, 8)]
    true, measured = np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])
    reference, _ = plant_from_params(params).process("voltage", u)
    assert np.array_equal(measured, reference)
    # The sensor's share: 0.02 um rms of noise, quantised on 2 * 10 um / 2**16 steps.
    noise = measured - true
    assert 0.018 < np.std(noise) < 0.022 and abs(np.mean(noise)) < 2e-3
    # Without noise and ADC the sensor passes the truth through exactly.
    clean = TubeSimCore(tube_params(sensor_noise_rms=0.0, adc_bits=0))
    clean.accept(0, u, FS, "voltage", "V")
    t, m = clean.simulate_with_truth(u)
    assert np.array_equal(t, m) and np.array_equal(t, true)
    assert np.ptp(t) > 1.0
