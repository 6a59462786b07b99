"""GeneratorCore and FeedforwardCore: what the two nodes stream, without ROS."""

import numpy as np
import pytest
from piezo_feedforward.feedforward import FeedforwardCore
from piezo_feedforward.generator import GeneratorCore
from piezo_model.builders.amplifier import drive_limits_from_params
from piezo_model.parameters import defaults

FS = 63000.0
B = 1024


def generator(**kw):
    return GeneratorCore({**defaults("trajectory_generator"), **kw}, kw.pop("start_sample", 0))


def feedforward(**kw):
    events = []
    core = FeedforwardCore({**defaults("feedforward"), **kw}, lambda *e: events.append(e))
    return core, events


# ----------------------------------------------------------------------------- generator
def test_duration_rounds_up_to_whole_blocks_and_blocks_are_contiguous():
    g = generator(duration_s=2.5 * B / FS)
    blocks = []
    while (b := g.next_block()) is not None:
        blocks.append(b)
    assert [f for f, _ in blocks] == [0, B, 2 * B]
    assert all(len(y) == B for _, y in blocks) and g.done


def test_start_sample_and_description():
    g = GeneratorCore({**defaults("trajectory_generator"), "frequency_hz": 25.0}, 10 * B)
    assert g.next_block()[0] == 10 * B
    d = g.describe()
    assert (d.period_samples, d.first_sample, d.frequency_hz) == (2520, 10 * B, 25.0)


def test_realtime_pacing_sends_the_lead_then_one_block_per_period():
    g = generator(realtime=True, lead_s=0.1)
    g.start(100.0)
    n, skipped = g.due_realtime(100.0)
    assert skipped == 0 and n == int(np.floor(0.1 * FS / B)) + 1   # the lead, then the block due now
    for _ in range(n):
        g.next_block()
    assert g.due_realtime(100.0 + 0.5 * B / FS) == (0, 0)
    assert g.due_realtime(100.0 + 1.0 * B / FS) == (1, 0)


def test_a_stall_longer_than_max_lag_skips_to_now_and_counts_it():
    g = generator(realtime=True, lead_s=0.1, max_lag_s=0.5)
    g.start(0.0)
    for _ in range(g.due_realtime(0.0)[0]):
        g.next_block()
    sent = g.next_sample
    n, skipped = g.due_realtime(2.0)          # the process was stopped for 2 s
    now_block = int(np.floor(2.0 * FS / B)) * B
    assert g.next_sample == now_block and skipped == now_block - sent > 0
    assert n == int(np.floor(0.1 * FS / B)) + 1
    assert g.skipped_samples == skipped


def test_batch_flow_control_credits_only_what_was_sent():
    g = generator(max_blocks_ahead=4)
    assert g.due_batch() == 4
    for _ in range(4):
        g.next_block()
    assert g.due_batch() == 0
    assert g.on_measured(0, B) and g.due_batch() == 1
    # A measured block far ahead (a second graph, a corrupt index) is ignored, not credited.
    assert not g.on_measured(10**12, B) and g.due_batch() == 1
    assert g.measured_ignored == 1


def test_change_cross_fades_from_the_next_block():
    g = generator(frequency_hz=10.0, transition_s=0.01)
    _, y0 = g.next_block()
    desc = g.change({"frequency_hz": 50.0})
    assert desc.first_sample == B and desc.transition_samples == 630 and desc.period_samples == 1260
    _, y1 = g.next_block()
    assert abs(y1[0] - y0[-1]) < 0.01   # no step at the switch
    with pytest.raises(ValueError):
        g.change({"frequency_hz": -1.0})
    assert g.describe().period_samples == 1260   # a refused change changes nothing


# ----------------------------------------------------------------------------- feedforward
def _triangle(n_blocks, first=0, f=75.0):
    g = GeneratorCore({**defaults("trajectory_generator"), "frequency_hz": f}, first)
    return [g.next_block() for _ in range(n_blocks)]


def _run(core, blocks):
    out = []
    for first, y in blocks:
        o, _ = core.push_desired(first, y, FS)
        out += o
    return out


@pytest.mark.parametrize("mode", ["dc_gain", "optimal_inverse"])
def test_absurd_finite_desired_is_clamped_and_does_not_poison(mode):
    blocks = _triangle(30)
    ref, _ = feedforward(mode=mode)
    bad, events = feedforward(mode=mode)
    poisoned = list(blocks)
    poisoned[8] = (poisoned[8][0], np.full(B, 1e300))
    out_ref, out = _run(ref, blocks), _run(bad, poisoned)
    assert [f for f, _ in out] == [f for f, _ in out_ref] and out[0][0] == 0
    u_ref = np.concatenate([u for _, u in out_ref])
    u = np.concatenate([u for _, u in out])
    # Clamped to +-position_limit_um (1000 um) before the filter: bounded by that times sum |h|.
    assert np.all(np.isfinite(u))
    assert np.max(np.abs(u)) <= 1000.0 * np.sum(np.abs(bad.fir.taps)) * (1 + 1e-9)
    # The FIR has a finite memory: from one filter length after the bad block on, identical.
    clean_from = 9 * B + len(bad.fir.taps)
    assert len(u) > clean_from + 4 * B
    np.testing.assert_allclose(u[clean_from:], u_ref[clean_from:], rtol=0, atol=1e-9)
    assert not np.array_equal(u[8 * B:9 * B], u_ref[8 * B:9 * B])
    assert any(e[0] == "clamped" and e[3] == B for e in events)


def test_gap_starts_a_new_segment_at_its_index():
    core, events = feedforward(mode="dc_gain")
    blocks = _triangle(6)
    out = _run(core, blocks[:3] + blocks[4:])
    assert [f for f, _ in out] == [0, B, 2 * B, 4 * B, 5 * B]
    assert [e[0] for e in events] == ["missing_samples", "gap"] and events[0][3] == 1024
    assert "samples 3072..4095 never arrived" in events[1][1]


def test_saturation_is_predicted_from_the_amplifiers_limits():
    core, events = feedforward(mode="dc_gain", limit_check_samples=4096)
    core.set_drive_limits(drive_limits_from_params({**defaults("amplifier"), "output_voltage_limit_v": 100.0}))
    g = GeneratorCore({**defaults("trajectory_generator"), "frequency_hz": 10.0, "amplitude_um": 50.0}, 0)
    _run(core, [g.next_block() for _ in range(8)])
    warn = [e for e in events if e[0] == "saturation_predicted"]
    assert warn and "voltage" in warn[0][1]
    assert core.predicted_peak_input_v == pytest.approx(50.0 / 0.30071037, rel=0.01)


def test_iterative_mode_waits_for_trajectory_and_limits_and_holds_blocks():
    core, _ = feedforward(mode="iterative")
    assert core.waiting_for == ["the trajectory (topic `trajectory`)", "the drive limits (topic `drive_limits`)"]
    blocks = _triangle(4)
    assert _run(core, blocks[:2]) == []
    core.set_trajectory(840, 0)
    core.set_drive_limits(drive_limits_from_params(defaults("amplifier")))
    assert core.waiting_for == []
    # The held blocks come out as soon as learning can start (a batch generator may be waiting for
    # measured blocks and send nothing more), in order.
    held, _ = core.release_held()
    assert [f for f, _ in held] == [0, 1024]
    out = _run(core, blocks[2:])
    assert [f for f, _ in out] == [2048, 3072]


def test_held_blocks_go_out_in_order_with_the_next_desired_block_when_not_released():
    released, _ = feedforward(mode="iterative")
    pushed, _ = feedforward(mode="iterative")
    blocks = _triangle(3)
    for core in (released, pushed):
        assert _run(core, blocks[:2]) == []
        core.set_trajectory(840, 0)
        core.set_drive_limits(drive_limits_from_params(defaults("amplifier")))
    via_release = released.release_held()[0] + _run(released, blocks[2:])
    via_push = _run(pushed, blocks[2:])     # no release_held: the next block drains the held ones first
    assert [f for f, _ in via_push] == [f for f, _ in via_release] == [0, 1024, 2048]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(via_push, via_release))
    assert np.ptp(np.concatenate([u for _, u in via_push])) > 1.0     # a real input, not zeros [V]
    assert pushed.release_held() == ([], [])                        # nothing left held


def test_refused_retune_changes_nothing():
    core, _ = feedforward(mode="optimal_inverse")
    before = core.fir
    assert "iterative" in core.validate_change({"mode": "iterative"})
    assert core.validate_change({"input_weight_r": 1e-3}) is None
    assert core.apply_change({"input_weight_r": 1e-3}) and core.fir is not before
