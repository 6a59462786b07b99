"""Iterative learning cores (learning, learning_stream, wave_table): convergence, limits, stream, files."""

import numpy as np
import pytest
from piezo_feedforward.learning import (
    InputLimits,
    IterativeLearner,
    LearningConfig,
    convergence_factor,
    uncertainty_bound,
)
from piezo_feedforward.learning_stream import LearningStream
from piezo_feedforward.trajectories import make_trajectory
from piezo_feedforward.wave_table import load_wave_table, save_wave_table
from piezo_model.limits import DriveLimits
from piezo_model.lti import load_model

FS = 63000.0


def periodic_plant(truth):
    """Steady-state periodic response of the ZOH-sampled linear truth to one period of u."""
    cache = {}

    def y_of(u):
        p = len(u)
        if p not in cache:
            f = np.arange(p // 2 + 1) * FS / p
            h = truth.zoh_frequency_response(f, FS)
            h[0] = h[0].real
            if p % 2 == 0:
                h[-1] = h[-1].real
            cache[p] = h
        return np.fft.irfft(cache[p] * np.fft.rfft(u), p)
    return y_of


def run(learner, y_of, n, noise=0.0, periods=2, seed=0):
    rng = np.random.default_rng(seed)
    recs = []
    for _ in range(n):
        y = y_of(learner.u)
        recs.append(learner.update(y[None, :] + noise * rng.standard_normal((periods, len(y)))))
        if learner.stopped:
            break
    return recs


def triangle(f):
    return make_trajectory("triangle", frequency_hz=f, sample_rate_hz=FS).one_period()


@pytest.mark.parametrize("name,f", [("table1_voltage", 75.0), ("table2_charge", 200.0), ("table1_voltage", 25.0)])
def test_converges_with_a_wrong_model_inside_the_stated_uncertainty(name, f):
    model = load_model(name)
    truth = model.perturbed(resonance_shift=0.02, damping_scale=1.4, gain_error=0.05)
    cfg = LearningConfig(learning_gain=0.7, resonance_uncertainty=0.03, damping_uncertainty=1.6,
                         gain_uncertainty=0.1, max_iterations=40, patience=40, min_improvement=0.0)
    lr = IterativeLearner(model, FS, triangle(f), cfg)
    # The stated bound covers the actual modelling error at every learned harmonic ...
    fl = lr.f_hz[lr.learned]
    actual = np.abs(truth.frequency_response(fl) / model.frequency_response(fl) - 1)
    assert np.all(actual <= lr.uncertainty[lr.learned] + 1e-9)
    # ... so the actual contraction |1 - a G_t / G_m| < 1 there.
    g_t = truth.zoh_frequency_response(fl, FS)
    g_m = model.zoh_frequency_response(fl, FS)
    assert np.all(np.abs(1 - lr.a[lr.learned] * g_t / g_m) < 1)
    assert np.all(lr.contraction[lr.learned] < 1)
    recs = run(lr, periodic_plant(truth), 40)
    first, last = recs[0]["repeatable_rms_percent"], recs[-1]["repeatable_rms_percent"]
    assert first > 0.3                           # the wrong model leaves a visible error
    assert last < 1e-3 * first and last < 1e-3   # % of range
    bands = [r["band_rms_percent"] for r in recs]
    assert all(b2 <= b1 * 1.0001 for b1, b2 in zip(bands, bands[1:]) if b1 > 1e-10)   # monotone to rounding


def test_gain_outside_the_condition_is_refused():
    for rho in (0.0, -0.5, 2.0, 3.0):
        with pytest.raises(ValueError, match="learning_gain"):
            LearningConfig(learning_gain=rho)
    with pytest.raises(ValueError, match="max_uncertainty"):
        LearningConfig(max_uncertainty=1.0)


def test_gain_is_limited_where_it_would_violate_the_condition():
    model = load_model("table2_charge")
    lr = IterativeLearner(model, FS, triangle(75.0), LearningConfig(learning_gain=1.9))
    d = lr.uncertainty
    # rho = 1.9 needs d < 2 / 1.9 - 1 = 0.053: the others are limited to a = 1 (kappa = d).
    assert lr.limited.any()
    assert np.all(lr.a[lr.limited] == 1.0)
    assert np.all(convergence_factor(lr.a, d)[lr.learned] < 1)
    assert np.all(d[lr.learned] < lr.config.max_uncertainty)


def test_model_error_beyond_the_stated_uncertainty_does_not_blow_up():
    model = load_model("table1_voltage")
    truth = model.perturbed(resonance_shift=0.08, damping_scale=1.0)   # 8 %: far outside a 0.5 % claim
    f = 225.0    # the fundamental sits between the model's (212.8 Hz) and the truth's (229.8 Hz) resonance
    g_t, g_m = truth.zoh_frequency_response([f], FS), model.zoh_frequency_response([f], FS)
    assert abs(1 - g_t / g_m)[0] > 1        # pure model inversion diverges at the fundamental
    cfg = LearningConfig(learning_gain=1.0, resonance_uncertainty=0.005, damping_uncertainty=1.0,
                         gain_uncertainty=0.0, measured_response=False, max_iterations=30)
    lr = IterativeLearner(model, FS, triangle(f), cfg)
    recs = run(lr, periodic_plant(truth), 30)
    assert lr.stopped
    assert any(r["action"] == "reverted" for r in recs) or recs[-1]["action"] == "stopped"
    initial = recs[0]["band_rms_percent"]
    worst = max(r["band_rms_percent"] for r in recs)
    assert worst < cfg.divergence_factor ** 2 * initial * 1.5     # caught, not run away
    final_err = periodic_plant(truth)(lr.u) - lr.y_d
    assert np.sqrt(np.mean(final_err**2)) / 4.0 * 100 <= recs[0]["repeatable_rms_percent"] * 1.0001
    # With an honest uncertainty the fundamental is not learned from the model but from the
    # measured response, and the learning converges.
    cfg2 = LearningConfig(learning_gain=0.7, resonance_uncertainty=0.1, damping_uncertainty=1.6,
                          max_iterations=40, patience=40, min_improvement=0.0)
    lr2 = IterativeLearner(model, FS, triangle(f), cfg2)
    assert not lr2.learned[round(f * lr2.period_samples / FS)]
    assert lr2.measured_candidates[round(f * lr2.period_samples / FS)]
    recs2 = run(lr2, periodic_plant(truth), 40)
    assert recs2[-1]["repeatable_rms_percent"] < 0.01 * recs2[0]["repeatable_rms_percent"]


def test_learned_input_never_exceeds_the_limits():
    model = load_model("table1_voltage")
    truth = model.perturbed(gain_error=-0.3)     # needs 43 % more input than the model says
    y_d = triangle(50.0)
    lr0 = IterativeLearner(model, FS, y_d)
    peak0 = np.max(np.abs(lr0.u))
    limits = InputLimits(DriveLimits("voltage", model.amplifier_gain, input_range_v=1.2 * peak0 / 0.9), margin=0.9)
    lr = IterativeLearner(model, FS, y_d, LearningConfig(max_iterations=20, patience=20), limits=limits)
    recs = run(lr, periodic_plant(truth), 20, noise=0.01)
    assert any(r["action"] == "limited" for r in recs)
    ok, pred = limits.check(lr.u, FS)
    assert ok and pred["peak_input_v"] <= 0.9 * limits.drive.input_range_v + 1e-12
    # And every table the learner produced on the way.
    lr = IterativeLearner(model, FS, y_d, LearningConfig(max_iterations=20, patience=20), limits=limits)
    y_of = periodic_plant(truth)
    for _ in range(20):
        lr.update(y_of(lr.u)[None, :])
        assert np.max(np.abs(lr.u)) <= 0.9 * limits.drive.input_range_v + 1e-12
        assert limits.check(lr.u, FS)[0]


def test_noise_is_averaged_and_learning_stops_keeping_the_best_table():
    model = load_model("table2_charge")
    truth = model.perturbed(resonance_shift=-0.01, damping_scale=1.3)
    lr = IterativeLearner(model, FS, triangle(100.0), LearningConfig(learning_gain=0.5, max_iterations=60))
    assert lr.best_iteration is None                          # nothing measured yet
    recs = run(lr, periodic_plant(truth), 60, noise=0.03, periods=3)
    assert lr.stopped and lr.stop_reason == "no_improvement"
    # The table kept is the one that measured lowest (the first of equals), and it is not the last one tried.
    lowest = min(recs, key=lambda r: r["band_rms_percent"])["iteration"]
    assert lr.best_iteration == lowest == recs[-1]["best_iteration"]
    assert 0 < lr.best_iteration < recs[-1]["iteration"]
    err = periodic_plant(truth)(lr.u) - lr.y_d
    assert 100 * np.sqrt(np.mean(err**2)) / 4.0 < 0.2      # repeatable error far below the 0.75 % noise
    assert recs[-1]["raw_rms_percent"] > 0.7                  # the raw error cannot beat the noise


def test_uncertainty_bound_contains_the_family():
    model = load_model("table1_voltage")
    f = np.array([10.0, 150.0, 212.0, 300.0, 1000.0])
    d = uncertainty_bound(model, f, 0.03, 1.6, 0.1)
    for s, z, g in ((0.03, 1.6, 0.1), (-0.03, 1 / 1.6, -0.1), (0.0, 1.0, 0.0)):
        t = model.perturbed(resonance_shift=s, damping_scale=z, gain_error=g)
        assert np.all(np.abs(t.frequency_response(f) / model.frequency_response(f) - 1) <= d + 1e-12)
    assert d[2] > 1 and d[0] < 0.11


def _stream_sim(ls, truth, n_blocks, block=1000, latency=7, drop_measured=(), f=75.0):
    """Blocks through a LearningStream with a linear truth (periodic steady state per sample) and latency."""
    traj = make_trajectory("triangle", frequency_hz=f, sample_rate_hz=FS)
    y_of = periodic_plant(truth)
    queue, events, outs_all = [], [], []
    for b in range(n_blocks):
        n0 = b * block
        outs, ev = ls.push_desired(n0, traj.samples(n0, block))
        events += ev
        for f0, u in outs:
            outs_all.append((f0, u))
            # steady-state response of the table version in use (quasi-static, fine for a linear check)
            ph = np.mod(np.arange(f0, f0 + len(u)), ls.period_samples)
            y = y_of(ls.version.table)[ph] if ls.version is not None else np.zeros(len(u))
            queue.append((f0, y))
        while len(queue) > latency:
            f0, y = queue.pop(0)
            if f0 // block in drop_measured:
                continue
            events += ls.push_measured(f0, y)
    return events, outs_all


def test_stream_aligns_by_sample_index_skips_gaps_and_learns():
    model = load_model("table2_charge")
    truth = model.perturbed(resonance_shift=-0.01, damping_scale=1.3)
    p = 840
    ls = LearningStream(model, FS, p, LearningConfig(max_iterations=30), settle_samples=0, periods_per_iteration=2,
                        crossfade_samples=100)
    events, outs = _stream_sim(ls, truth, 300, drop_measured={40, 41})
    kinds = [e["kind"] for e in events]
    assert "learning_started" in kinds and "period_gap" in kinds
    its = [e for e in events if e["kind"] == "iteration"]
    assert len(its) >= 5
    assert its[-1]["repeatable_rms_percent"] < 0.05 * its[0]["repeatable_rms_percent"]
    # Contiguous output from sample 0, aligned with the trajectory's phase; tables change only at
    # period boundaries.
    firsts = [f0 for f0, _ in outs]
    assert firsts[0] == 0 and all(b == a + len(u) for (a, u), b in zip(outs, firsts[1:]))
    starts = [e["table_start_sample"] for e in its if "table_start_sample" in e]
    assert starts and all(s % p == 0 for s in starts)
    # No iteration used a period measured before its table took effect: each update came after the
    # previous table's start (latency respected).
    assert all(b > a for a, b in zip(starts, starts[1:]))


def test_stream_holds_output_until_a_period_is_known_and_replays_a_loaded_table(tmp_path):
    model = load_model("table1_voltage")
    p = 2520   # 25 Hz
    ls = LearningStream(model, FS, p, learning_enabled=False)
    traj = make_trajectory("triangle", frequency_hz=25.0, sample_rate_hz=FS)
    outs, _ = ls.push_desired(0, traj.samples(0, 1000))
    assert outs == [] and not ls.ready
    outs, ev = ls.push_desired(1000, traj.samples(1000, 2000))
    assert ls.ready and [o[0] for o in outs] == [0, 1000]
    path = save_wave_table(tmp_path / "table.npy", ls.table)
    u = load_wave_table(path, p)
    np.testing.assert_array_equal(u, ls.table)
    with pytest.raises(ValueError, match="period"):
        load_wave_table(path, p + 1)
    ls2 = LearningStream(model, FS, p, initial_u=u * 1.01, learning_enabled=False)
    outs, _ = ls2.push_desired(5 * p + 7, traj.samples(5 * p + 7, 3 * p))
    np.testing.assert_allclose(outs[0][1][:10], 1.01 * u[7:17])
    # A changed trajectory restarts the collection.
    _, ev = ls2.push_desired(8 * p + 7, 2 * traj.samples(8 * p + 7, 100))
    assert any(e["kind"] == "trajectory_changed" for e in ev)
    with pytest.raises(ValueError):
        save_wave_table(tmp_path / "table.txt", u)
