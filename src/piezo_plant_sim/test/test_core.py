"""TubeSimCore and DaqFifo, without ROS: clamps, quantity rules, and the wall-clock FIFO."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from piezo_model.parameters import defaults
from piezo_plant_sim.core import DaqFifo, TubeSimCore

FS = 63000.0
B = 1024


def tube(**kw):
    events = []
    return TubeSimCore({**defaults("tube_sim"), "sensor_noise_rms": 0.0, **kw}, lambda *e: events.append(e)), events


def test_absurd_drive_is_clamped_reported_and_does_not_poison():
    ref, _ = tube(hysteresis_enabled=False, adc_bits=0)
    bad, events = tube(hysteresis_enabled=False, adc_bits=0)
    u = 50 * np.sin(2 * np.pi * 25 * np.arange(30 * B) / FS)
    blocks = np.split(u, 30)
    poisoned = list(blocks)
    poisoned[5] = np.full(B, 1e300)
    y_ref = np.concatenate([ref.simulate(ref.accept(k * B, b, FS, "voltage", "V").samples)
                            for k, b in enumerate(blocks)])
    y = np.concatenate([bad.simulate(bad.accept(k * B, b, FS, "voltage", "V").samples)
                        for k, b in enumerate(poisoned)])
    assert np.all(np.isfinite(y))
    # Clamped at 1000 V: the tube swings (26 um off) but that is a linear transient that decays
    # (x4.8 every 3 blocks, the damping of the 210 Hz mode); 0.4 s later the runs agree to 1 nm.
    diff = [np.max(np.abs(y[k * B:(k + 1) * B] - y_ref[k * B:(k + 1) * B])) for k in range(5, 30, 3)]
    assert all(b < a / 3 for a, b in zip(diff, diff[1:])), diff
    assert diff[-1] < 1e-3
    assert any(e[0] == "drive_clamped" and e[3] == B for e in events)


def test_nan_drive_held_and_reported():
    t, events = tube()
    acc = t.accept(0, np.array([1.0, np.nan, 2.0]), FS, "voltage", "V")
    assert acc.samples.tolist() == [1.0, 1.0, 2.0]
    assert events[-1][0] == "nonfinite"


def test_stream_quantity_is_fixed_by_its_first_block():
    t, events = tube()
    first = t.accept(0, np.zeros(16), FS, "voltage", "V")
    assert first.verdict.kind == "first" and first.first_sample == 0 and len(first.samples) == 16
    assert t.accept(16, np.zeros(16), FS, "charge", "C") is None
    assert events[-1][0] == "bad_kind" and t.intake.expected == 16


# ---------------------------------------------------------------------------------- DaqFifo
def fifo(prefill=4, capacity=64):
    return DaqFifo(FS, B, prefill * B, capacity * B)


def test_clock_starts_after_prefill_at_the_first_index():
    f = fifo()
    for k in range(3):
        f.push(10 * B + k * B, np.ones(B), now=0.0)
        assert not f.running
    f.push(13 * B, np.ones(B), now=0.5)
    assert f.running and f.c0 == 10 * B and f.t0 == 0.5
    assert f.lead_s(0.5) == 4 * B / FS
    assert f.due(0.5) == []
    tr = f.due(0.5 + B / FS)
    assert len(tr) == 1 and tr[0].first_sample == 10 * B and tr[0].held == 0


def test_underrun_holds_and_late_samples_are_dropped():
    f = fifo()
    for k in range(4):
        f.push(k * B, np.full(B, float(k)), now=0.0)
    trs = f.due(6 * B / FS)          # 6 transfers due, 4 queued
    assert [t.held for t in trs] == [0, 0, 0, 0, B, B]
    assert f.counts["underrun_samples"] == 2 * B
    # Block 4 arrives now: its time has passed, it is never played.
    assert f.push(4 * B, np.ones(B), now=6 * B / FS) == "late"
    assert f.counts["late_samples"] == B
    # Block 7 is on time and plays at its own index.
    f.push(6 * B, np.ones(B), now=6 * B / FS)
    tr = f.due(7 * B / FS)
    assert [(a, len(d)) for a, d in tr[0].pieces] == [(6 * B, B)]


def test_far_ahead_block_reanchors_and_prefills_again():
    f = fifo(prefill=2, capacity=8)
    f.push(0, np.ones(B), 0.0)
    f.push(B, np.ones(B), 0.0)
    assert f.running
    assert f.push(10**12, np.ones(B), 0.0) == "reanchored"
    assert not f.running and f.counts["restarts"] == 1


def test_segments_cover_the_transfer_in_order():
    f = fifo(prefill=1)
    f.push(0, np.ones(B), 0.0)
    f.push(B + 100, np.ones(200), 0.0)
    trs = f.due(2 * B / FS)
    segs = [(a, d if isinstance(d, int) else len(d)) for a, d in trs[1].segments()]
    assert segs == [(B, 100), (B + 100, 200), (B + 300, B - 300)]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(-8, 40), st.floats(0.0, 0.02)), min_size=1, max_size=40))
def test_every_sample_is_played_held_or_counted(arrivals):
    # Blocks arrive in any order at increasing times; every pushed sample ends up played,
    # late, overflowed, discarded or still queued, and every transfer adds up.
    f = fifo(prefill=2, capacity=16)
    now, pushed, out_samples, held = 0.0, 0, 0, 0
    for k, dt in arrivals:
        now += dt
        first = max(0, k) * B
        f.push(first, np.ones(B), now)
        pushed += B
        for tr in f.due(now):
            played = sum(len(d) for _, d in tr.pieces)
            assert played + tr.held == B
            out_samples += played
            held += tr.held
    c = f.counts
    assert out_samples == c["played_samples"] and held == c["underrun_samples"]
    # Blocks the sequencer would call duplicates are trimmed by the FIFO's own overlap rule; the
    # rest is accounted for exactly.
    accounted = (c["played_samples"] + c["late_samples"] + c["overflow_samples"] + c["restart_discarded_samples"]
                 + f.queued_samples)
    assert accounted <= pushed
    assert f.queued_samples == sum(len(d) for _, d in f.queue)
