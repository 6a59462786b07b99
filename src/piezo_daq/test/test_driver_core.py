"""The driver's pure core: alignment of axes, clipping, NaN never written, ramps within the slew limit, faults.

A fake card stands for the nidaqmx tasks: data-paced (what is written is generated at once), AI sample n
= AO sample n - 1, faults injected on the k-th call. The real-time tests run the I/O thread on simulated
time (:class:`SimClock`): the card's clock and the producer's schedule are functions of it, so what
they check does not depend on how loaded the machine is.
"""

from __future__ import annotations

import collections
import math
import time

import numpy as np
import pytest
from piezo_daq.assembly import AxisQueue, BlockAssembler
from piezo_daq.clocks import DeviceClock, HostClock
from piezo_daq.device_seam import DeviceFault
from piezo_daq.driver_core import DriverCore
from piezo_daq.measured import MeasuredStream
from piezo_daq.output_guard import clip_block, ramp_to_zero
from piezo_daq.parameters import driver_settings
from piezo_model.parameters import defaults
from piezo_model.stop_ramp import stop_ramp_samples

B = 256
FS = 63000.0


class FakeCard:
    """Data-paced loopback card: AI[n] = AO[n - 1] (before the first tick: the held output)."""

    def __init__(self, n_channels: int, rate_hz: float = FS):
        self.n = n_channels
        self.rate_hz = rate_hz
        self.held = np.zeros(n_channels)
        self.stream: list[np.ndarray] = []
        self.all_written: list[np.ndarray] = []
        self.ai_pos = 0
        self.calls: list = []
        self.counts = collections.Counter()
        self.faults: dict = {}  # (op, nth call) -> DeviceFault (or callable(out) -> DeviceFault)
        self.generated_answer = None

    def _maybe_fail(self, op, out=None):
        self.counts[op] += 1
        fault = self.faults.get((op, self.counts[op]))
        if callable(fault):
            fault = fault(out)
        if fault is not None:
            raise fault

    def _ao(self) -> np.ndarray:
        return np.concatenate(self.stream, axis=1) if self.stream else np.zeros((self.n, 0))

    def start(self, prefill):
        self._maybe_fail("start")
        self.calls.append("start")
        self.prev = self.held.copy()
        self.stream = [prefill.copy()]
        self.all_written.append(prefill.copy())
        self.ai_pos = 0

    def write(self, block):
        self._maybe_fail("write")
        assert np.all(np.isfinite(block)), "a non-finite sample reached the card"
        self.stream.append(block.copy())
        self.all_written.append(block.copy())

    def read(self, out, n):
        self._maybe_fail("read", out)
        ao = self._ao()
        delayed = np.concatenate([self.prev[:, None], ao[:, :-1]], axis=1)
        k = min(n, ao.shape[1] - self.ai_pos)
        out[:, :k] = delayed[:, self.ai_pos:self.ai_pos + k]
        self.ai_pos += k
        return k

    def generated(self):
        return self.generated_answer if self.generated_answer is not None else self._ao().shape[1]

    def stop(self):
        self.calls.append("stop")
        self._maybe_fail("stop")
        ao = self._ao()
        if ao.shape[1]:
            self.held = ao[:, -1].copy()

    def ramp(self, ramp):
        self.calls.append(("ramp", ramp.copy()))
        self._maybe_fail("ramp")
        self.held = ramp[:, -1].copy()

    def written(self) -> np.ndarray:
        return np.concatenate(self.all_written, axis=1)


def settings(**kw):
    v = defaults("daq_driver")
    v.update(block_size=B, prefill_blocks=2, realtime=False, axis_timeout_s=0.05)
    v.update(kw)
    return driver_settings(v)


class Harness:
    def __init__(self, s, card=None, clock=None, start=True):
        self.s = s
        self.card = card or FakeCard(s.n_axes)
        self.blocks = collections.defaultdict(list)
        self.events: list = []
        self.states: list = []
        self.core = DriverCore(s, lambda a, f, x: self.blocks[a].append((f, x.copy())),
                               lambda k, d, level, c: self.events.append((k, d, level, c)),
                               lambda n, d: self.states.append((n, d)), clock=clock)
        if start:
            self.core.start(self.card)

    def feed(self, axis, first, x):
        return self.core.accept(axis, first, x, FS)

    def wait(self, pred, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not pred():
            time.sleep(0.005)
        return pred()

    def measured(self, axis=0) -> dict:
        return dict(self.blocks[axis])

    def kinds(self):
        return [e[0] for e in self.events]


def signal(first, n, amp=3.0):
    k = first + np.arange(n)
    return amp * np.sin(2 * np.pi * k / 1000.0)


# ------------------------------------------------------------------------------------ pure pieces
def test_clip_counts_per_axis_and_ramp_stays_within_the_slew_limit():
    block, counts = clip_block(np.array([[1.0, 11.0, -12.0], [0.0, 9.0, 10.0]]), 10.0)
    assert counts.tolist() == [2, 0] and block.tolist() == [[1.0, 10.0, -10.0], [0.0, 9.0, 10.0]]
    start = np.array([7.3, -2.0])
    # 7.3 V at 0.1 V per sample: a raised cosine needs 115 samples (a linear ramp 73), both axes alike.
    ramp = ramp_to_zero(start, 0.1, B)
    assert ramp.shape[1] % B == 0 and ramp.shape[1] >= 115
    steps = np.diff(np.concatenate([start[:, None], ramp], axis=1), axis=1)
    assert np.max(np.abs(steps)) <= 0.1 + 1e-12 and np.max(np.abs(steps)) > 0.099
    assert np.all(ramp[:, -1] == 0.0) and np.all(ramp[:, 115:] == 0.0) and np.all(ramp[:, 113] != 0.0)
    assert ramp_to_zero(np.zeros(1), 0.1, B).shape == (1, B)  # at rest: one block of zeros, confirmed


def test_the_stop_ramp_is_a_raised_cosine_over_stop_ramp_s():
    """At the default slew limit (5.3 V per AO sample) a linear ramp from 7.3 V takes 2 samples: a step."""
    s = settings()
    assert s.stop_ramp_s == 0.05 and s.stop_ramp_samples == 3150 and s.ramp_step_v > 5.0
    start = np.array([7.3, -2.0])
    ramp = ramp_to_zero(start, s.ramp_step_v, B, s.stop_ramp_samples)
    n = 3150
    assert ramp.shape == (2, 13 * B) and np.all(ramp[:, n - 1:] == 0.0)
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(ramp[:, :n], start[:, None] * (1 + np.cos(np.pi * k / n))[None, :] / 2,
                               rtol=1e-12, atol=1e-14)
    steps = np.abs(np.diff(np.concatenate([start[:, None], ramp], axis=1), axis=1))
    assert steps.max() <= 7.3 * np.sin(np.pi / (2 * n)) * (1 + 1e-9)  # 3.6 mV per sample
    # value and slope continuous at both ends: first and last steps ~ pi / (2 n) of the largest
    assert steps[0, 0] < 1e-3 * steps[0].max() and steps[0, n - 1] < 1e-3 * steps[0].max()


def test_device_clock_is_a_lower_bound_reanchored_by_reads():
    c = DeviceClock(1000.0)
    c.started(0, 10.0)
    assert c.estimate(10.5) == pytest.approx(500)
    c.observed(400, 10.5)  # behind the estimate: keeps the estimate
    assert c.estimate(10.5) == pytest.approx(500)
    c.observed(700, 10.5)  # ahead: the card is faster than the host thinks
    assert c.estimate(10.6) == pytest.approx(800) and c.time_of(900) == pytest.approx(10.7)


def test_axis_queue_keeps_what_it_has_and_takes_with_a_mask():
    q = AxisQueue()
    assert q.insert(0, np.arange(10.0)) == 10
    assert q.insert(5, np.full(10, -1.0)) == 5  # the overlap [5, 10) is already queued
    assert q.runs() == [(0, 15)]
    values, present, pieces = q.take(12, 6)
    assert present.tolist() == [True] * 3 + [False] * 3 and np.isnan(values[3:]).all()
    assert pieces == [(12, 3, 15)]
    assert q.runs() == [(0, 12)]  # before the taken range: left (only a restarted stream's head is ever there)
    assert q.drop_before(11) == 11 and q.runs() == [(11, 12)]


def test_assembler_aligns_axes_and_refuses_late_far_and_too_much():
    asm = BlockAssembler(2, capacity_samples=1000, horizon_samples=500)
    asm.push(0, 100, np.zeros(300))
    asm.push(1, 0, np.zeros(250))
    asm.push(1, 250, np.zeros(200))
    assert asm.start_index(200) == 100 and asm.start_index(400) is None
    asm.begin(100)
    asm.take(100, 50)
    assert asm.push(0, 0, np.zeros(100)) == ("late", 100)
    assert asm.push(0, 120, np.zeros(100)) == ("late", 30)
    assert asm.push(1, 800, np.zeros(10)) == ("far_ahead", 10)
    assert asm.push(1, 450, np.zeros(900)) == ("overflow", 900)


def test_one_measured_block_per_input_block_whatever_the_transfer_and_read_sizes():
    m = MeasuredStream()
    # input blocks of 600 samples, written in transfers of 256 with one held stretch, read in odd pieces
    inputs = [(0, 600), (600, 600), (1500, 600)]  # samples 1200..1499 never came: held
    for first in range(0, 2304, 256):
        pieces = []
        for a, n in inputs:
            lo, hi = max(a, first), min(a + n, first + 256)
            if lo < hi:
                pieces.append((lo, hi - lo, a + n))
        m.wrote(pieces, first, 256)
    truth = np.arange(2304, dtype=float)
    out = []
    pos = 0
    for size in (100, 413, 700, 1, 1000, 90):
        out += m.read(pos, truth[pos:pos + size])
        pos += size
    assert [(f, len(x)) for f, x in out] == [(0, 600), (600, 600), (1500, 600)]
    assert all(np.array_equal(x, truth[f:f + len(x)]) for f, x in out)
    m.wrote_ramp(2304, 256)
    assert m.flush() == []  # the ramp was never read


# ------------------------------------------------------------------------------------ the core
def test_stream_writes_what_came_measures_it_once_and_ramps_to_zero_on_stop():
    h = Harness(settings())
    x = np.concatenate([signal(k * B, B) for k in range(12)])
    x[300:305] = 42.0      # beyond +-10 V: clipped
    x[700] = np.nan        # never written: held
    x[701] = np.inf
    for k in range(12):
        h.feed(0, k * B, x[k * B:(k + 1) * B])
    assert h.wait(lambda: len(h.blocks[0]) == 12)
    assert h.core.stop()
    written = h.card.written()[0]
    want = x.copy()
    want[700:702] = want[699]
    want = np.clip(want, -10, 10)
    assert np.array_equal(written[:12 * B], want)
    got = h.measured()
    assert sorted(f for f in got if f < 12 * B) == [k * B for k in range(12)]
    stream = np.concatenate([got[k * B] for k in range(12)])
    assert stream[0] == 0.0 and np.array_equal(stream[1:], written[:12 * B - 1])
    # the ramp: from the last written value to exactly 0 within the slew limit, measured and published
    tail = written[12 * B - 1:]
    assert np.max(np.abs(np.diff(tail))) <= h.s.ramp_step_v + 1e-12 and tail[-1] == 0.0
    # a raised cosine over stop_ramp_s (3150 samples), not a step at the slew limit
    assert np.max(np.abs(np.diff(tail))) <= abs(tail[0]) * np.sin(np.pi / 6300) * (1 + 1e-9)
    assert np.count_nonzero(tail[1:]) == 3150 - 1
    assert any(f >= 12 * B for f in got)  # the ramp's measured block
    assert h.card.calls[-1] == "stop"
    kinds = h.kinds()
    assert kinds.count("ao_clipped") == 1 and ("ao_clipped", 5) in [(e[0], e[3]) for e in h.events]
    assert ("nonfinite", 2) in [(e[0], e[3]) for e in h.events]
    assert h.states[-1][0] == "stopped" and h.core.outcome is None


def test_random_input_never_reaches_the_card_non_finite_or_out_of_range():
    rng = np.random.default_rng(3)
    h = Harness(settings(ao_range_v=5.0))
    for k in range(20):
        x = rng.normal(0, 20, B)
        x[rng.random(B) < 0.1] = np.nan
        x[rng.random(B) < 0.05] = np.inf * rng.choice([-1, 1])
        x[rng.random(B) < 0.02] = 1e300
        h.feed(0, k * B, x)
    assert h.wait(lambda: len(h.blocks[0]) == 20)
    assert h.core.stop()
    w = h.card.written()
    assert np.all(np.isfinite(w)) and np.max(np.abs(w)) <= 5.0


def test_two_axes_are_written_together_by_index_and_a_missing_axis_holds():
    s = settings(axes=["/x", "/y"], ao_channel="ao0:1", ai_channel="ai0:1")
    h = Harness(s)
    for k in range(10):
        h.feed(0, k * B, np.full(B, 1.0 + k))
        if k != 6:  # axis y misses block 6
            h.feed(1, k * B, np.full(B, -1.0 - k))
    assert h.wait(lambda: len(h.blocks[0]) == 10 and len(h.blocks[1]) == 9)
    assert h.core.stop()
    w = h.card.written()
    assert np.all(w[0, :10 * B] == np.repeat(1.0 + np.arange(10), B))
    y = np.repeat(-1.0 - np.arange(10), B)
    y[6 * B:7 * B] = -6.0  # held at block 5's last value
    assert np.all(w[1, :10 * B] == y)
    assert sorted(h.measured(0))[:10] == [k * B for k in range(10)]
    assert 6 * B not in h.measured(1) and sorted(h.measured(1))[:9] == [k * B for k in range(10) if k != 6]
    assert "y_input_late" in h.kinds() and "y_gap" in h.kinds() and "x_input_late" not in h.kinds()
    assert h.core.snapshot()["held_samples"] == [0, B]


def test_the_stream_starts_where_every_axis_has_the_prefill():
    s = settings(axes=["/x", "/y"], ao_channel="ao0:1", ai_channel="ai0:1")
    h = Harness(s)
    h.feed(0, 0, np.ones(B))       # x from 0, y only from 2B: the stream starts at 2B
    h.feed(0, B, np.ones(B))
    h.feed(1, 2 * B, np.ones(B))
    time.sleep(0.05)
    assert h.card.calls == []
    for k in (2, 3):
        h.feed(0, k * B, np.ones(B))
    h.feed(1, 3 * B, np.ones(B))
    assert h.wait(lambda: "start" in h.card.calls)
    assert h.core.engine.start_index == 2 * B
    assert any(e[0] == "x_late_dropped" and e[3] == 2 * B for e in h.events)
    h.core.stop()


@pytest.mark.parametrize("kind", ["ao_underflow", "ai_overflow", "clock_stalled", "device_error"])
def test_a_device_fault_stops_ramps_from_the_held_output_and_ends(kind):
    h = Harness(settings(output_current_limit_a=1e-3))  # a slow ramp: 0.053 V per sample
    h.card.faults[("write", 4)] = DeviceFault(kind, "DAQmx error -200290: gone", alive=True, code=-200290)
    for k in range(12):
        h.feed(0, k * B, np.full(B, 2.5 + 0.01 * k))
    assert h.wait(lambda: not h.core.running)
    assert h.core.outcome.kind == kind
    ramp = [c for c in h.card.calls if isinstance(c, tuple)]
    assert h.card.calls.index("stop") < h.card.calls.index(ramp[0])
    r = ramp[0][1][0]
    held = h.card.written()[0, h.card.generated() - 1]
    assert np.max(np.abs(np.diff(np.concatenate([[held], r])))) <= h.s.ramp_step_v + 1e-12 and r[-1] == 0.0
    assert np.max(np.abs(np.diff(np.concatenate([[held], r])))) <= abs(held) * np.sin(np.pi / 6300) * (1 + 1e-9)
    err = [e for e in h.events if e[0] == kind]
    assert err and err[0][2] == 2 and "ramped" in err[0][1] and "going inactive" in err[0][1]
    assert h.states[-1][0] == "fault"
    # everything that was measured before the fault was published
    assert sorted(h.measured()) == [k * B for k in range(len(h.blocks[0]))]


def test_the_held_output_after_an_underflow_is_the_last_sample_generated():
    h = Harness(settings(output_current_limit_a=1e-3))
    h.card.generated_answer = 3 * B + 10  # the card stopped inside block 3 (forced underflow)
    h.card.faults[("write", 3)] = DeviceFault("ao_underflow", "forced", alive=True)
    for k in range(6):
        h.feed(0, k * B, np.arange(B, dtype=float) / B + k)
    assert h.wait(lambda: not h.core.running)
    ramp = next(c for c in h.card.calls if isinstance(c, tuple))[1][0]
    held = 3 + 9 / B
    n = stop_ramp_samples(held, h.s.stop_ramp_samples, h.s.ramp_step_v)
    assert ramp[0] == pytest.approx(held * (1 + np.cos(np.pi / n)) / 2)
    assert np.max(np.abs(np.diff(np.concatenate([[held], ramp])))) <= h.s.ramp_step_v * (1 + 1e-12)


def test_a_lost_connection_ends_without_touching_the_card_and_says_so():
    h = Harness(settings())
    h.card.faults[("write", 3)] = DeviceFault("connection_lost", "write: gRPC UNAVAILABLE", alive=False)
    for k in range(8):
        h.feed(0, k * B, np.full(B, 1.5))
    assert h.wait(lambda: not h.core.running)
    assert "stop" not in h.card.calls and not any(isinstance(c, tuple) for c in h.card.calls)
    msg = next(e[1] for e in h.events if e[0] == "connection_lost")
    assert "cannot be reached" in msg and "1.5 V" in msg
    assert not h.core.outcome.alive


def test_a_failing_ramp_is_reported_with_the_value_the_output_holds():
    h = Harness(settings())
    h.card.faults[("write", 3)] = DeviceFault("clock_stalled", "read: timed out", alive=True)
    h.card.faults[("ramp", 1)] = DeviceFault("clock_stalled", "ramp: wait timed out", alive=True)
    for k in range(8):
        h.feed(0, k * B, np.full(B, 0.75))
    assert h.wait(lambda: not h.core.running)
    msg = next(e[1] for e in h.events if e[0] == "clock_stalled")
    assert "ramp to zero failed" in msg and "holds 0.75 V" in msg


def test_a_partial_read_before_a_fault_is_published():
    h = Harness(settings())

    def partial(out):
        out[:, :100] = 7.0
        return DeviceFault("clock_stalled", "read timed out", alive=True, samples_read=100)

    h.card.faults[("read", 3)] = partial
    for k in range(8):
        h.feed(0, k * B, np.full(B, 0.5))
    assert h.wait(lambda: not h.core.running)
    got = h.measured()
    assert sorted(got) == [0, B, 2 * B]
    assert len(got[2 * B]) == 100 and np.all(got[2 * B] == 7.0)
    assert h.core.snapshot()["partial_blocks"] == 1


def test_a_restarted_input_stream_reanchors_the_card():
    h = Harness(settings())
    for k in range(300):  # beyond the sequencer's resync distance (65536 samples)
        h.feed(0, k * B, np.full(B, 1.0))
    assert h.wait(lambda: len(h.blocks[0]) == 300)
    for k in range(4):  # the producer restarted at 0
        h.feed(0, k * B, np.full(B, -1.0))
    assert h.wait(lambda: h.card.calls.count("start") == 2)
    assert h.wait(lambda: sum(1 for f, _ in h.blocks[0] if f == 3 * B) == 2)
    assert [x[0] for f, x in h.blocks[0] if f == 3 * B] == [1.0, -1.0]
    assert "clock_reanchored" in h.kinds()
    h.core.stop()


class SimClock(HostClock):
    """Simulated host time [s]: it moves only when the I/O thread waits or the card reads.

    Producer blocks are scheduled at simulated times and fed (in the I/O thread) as the clock passes
    them, so a run is the same sequence of events on any machine, however loaded.
    """

    def __init__(self):
        self.t = 0.0
        self.arrivals: collections.deque = collections.deque()  # (time [s], feed) in time order

    def schedule(self, arrivals) -> None:
        self.arrivals = collections.deque(sorted(arrivals, key=lambda a: a[0]))

    def now(self) -> float:
        return self.t

    def advance_to(self, t: float) -> None:
        while self.arrivals and self.arrivals[0][0] <= t:
            at, feed = self.arrivals.popleft()
            self.t = max(self.t, at)
            feed()
        self.t = max(self.t, t)

    def wait(self, cond, timeout_s: float) -> None:
        nxt = self.arrivals[0][0] if self.arrivals else math.inf
        self.advance_to(min(self.t + timeout_s, nxt))


class SimCard(FakeCard):
    """A card whose sample clock runs on simulated time, ``speed`` times its nominal rate: a read returns once
    the clock has made its samples."""

    def __init__(self, n_channels: int, clock: SimClock, speed: float = 1.0):
        super().__init__(n_channels)
        self.clock = clock
        self.speed = speed

    def start(self, prefill):
        super().start(prefill)
        self.t0 = self.clock.now()

    def read(self, out, n):
        self.clock.advance_to(self.t0 + (self.ai_pos + n) / (self.rate_hz * self.speed))
        if not self.clock.arrivals:
            time.sleep(0.001)  # the producer is done: the test is about to stop us; leave it the CPU
        return super().read(out, n)


def run_on_simulated_time(s, arrivals_s, speed=1.0, last_block=None):
    """Feed block k (constant 0.01 * k V, ``s.block_size`` samples) at simulated time ``arrivals_s[k]``."""
    clock = SimClock()
    b = s.block_size
    h = Harness(s, SimCard(1, clock, speed), clock=clock, start=False)
    clock.schedule([(t, lambda k=k: h.feed(0, k * b, np.full(b, 0.01 * k))) for k, t in enumerate(arrivals_s)])
    h.core.start(h.card)
    last = (len(arrivals_s) - 1) * b if last_block is None else last_block * b
    assert h.wait(lambda: last in h.measured(), 60.0)
    h.core.stop()
    return h


def test_real_time_a_block_not_there_when_due_is_held_and_dropped_when_it_comes():
    """Upstream stalls 0.8 s before block 5, then sends the backlog at once and goes on on schedule."""
    b = 1024
    period = b / FS
    arrivals = [k * period for k in range(5)] + [max(4 * period + 0.8, k * period) for k in range(5, 80)]
    h = run_on_simulated_time(settings(realtime=True, block_size=b, prefill_blocks=3), arrivals)
    w = h.card.written()[0]
    # The card starts on blocks 0-2 (at block 2's arrival). Block 5 is due when the FIFO is down to one
    # block, at 6 periods, and comes at 4 periods + 0.8 s = 53.2 periods: every deadline from 6 to 53
    # passes without it, so the output holds block 4's value and the stream slips, 48 times, each time
    # at index 5 (a slip consumes no index). Holds after the producer ended (index 80) are left out.
    holds = [(first // b, n) for first, _, n in h.core.engine.hold_log if first < 80 * b]
    assert holds == [(5, b)] * 48
    assert np.all(w[5 * b:6 * b] == 0.04)
    # Block 5 is written when the backlog comes; then the oldest of the backlog is dropped, up to what the
    # slips added, keeping the prefill's 3 blocks queued: 48 - 3 = 45 blocks (6..50) dropped, once.
    measured = sorted(f // b for f in h.measured() if f < 80 * b)
    assert measured == list(range(6)) + list(range(51, 80))
    assert h.core.snapshot()["skips"] == 1
    assert [e[3] for e in h.events if e[0] == "late_dropped"] == [45 * b]
    assert "input_late" in h.kinds() and "input_resumed" in h.kinds()
    # What was written carries its own input: every measured block equals its input one tick later.
    for first, x in h.measured().items():
        if 0 < first < 80 * b:
            assert np.all(x[1:] == 0.01 * (first // b))


def test_a_card_faster_than_the_source_writes_every_block_once_with_its_own_index():
    """The card's clock 1 % fast against the producer's (its timebase, or drift), a 16 ms FIFO, the producer
    exactly on schedule: every input block is written, once, with its own index, and nothing is dropped."""
    b = 256
    n_blocks = 300  # 1.2 s: the 1 % eats 3 of the FIFO's 4 blocks, it does not run dry
    period = b / FS
    h = run_on_simulated_time(settings(realtime=True, block_size=b, prefill_blocks=4),
                              [k * period for k in range(n_blocks)], speed=1.01)
    got = h.measured()
    assert sorted(f for f in got if f < n_blocks * b) == [k * b for k in range(n_blocks)]
    for first, x in got.items():
        if 0 < first < n_blocks * b:
            assert np.all(x[1:] == 0.01 * (first // b))
    # Each block came before its deadline on the host's estimate of the card's clock: none was held.
    assert [first for first, _, _ in h.core.engine.hold_log if first < n_blocks * b] == []
    assert not any(e[0] == "late_dropped" for e in h.events)


@pytest.mark.xfail(strict=True, reason="the card's clock estimate is re-anchored only by reads that wait; a card "
                   "ahead of the host answers every read at once, so the drift is not seen before the FIFO runs dry")
def test_a_card_faster_than_the_source_slips_before_its_fifo_runs_dry():
    """What the module notes promise for a fast card (a hold now and then instead of an underflow), on a card
    that underflows when its clock passes what was written."""

    class DryingCard(SimCard):
        def read(self, out, n):
            k = super().read(out, n)
            made = (self.clock.now() - self.t0) * self.rate_hz * self.speed
            if made > self._ao().shape[1]:
                raise DeviceFault("ao_underflow", "the FIFO ran dry", alive=True)
            return k

    b = 256
    period = b / FS
    clock = SimClock()
    s = settings(realtime=True, block_size=b, prefill_blocks=4)
    h = Harness(s, DryingCard(1, clock, 1.01), clock=clock, start=False)
    clock.schedule([(k * period, lambda k=k: h.feed(0, k * b, np.full(b, 0.01 * k))) for k in range(600)])
    h.core.start(h.card)
    assert h.wait(lambda: 599 * b in h.measured() or not h.core.running, 60.0)
    h.core.stop()
    assert h.core.outcome is None and h.core.snapshot()["slips"] >= 1
