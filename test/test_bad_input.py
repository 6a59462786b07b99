"""A rogue publisher on each input topic: every kind of bad block is handled as documented.

For each consumer (amplifier on amplifier_input, tube_sim on drive, feedforward on
desired_position) the test node sends, one after the other, NaN/Inf blocks, a wrong
sample rate, a wrong quantity, a wrong unit, a duplicate, a reordered pair, an overlap,
a gap, a restart, an empty block and oversized blocks (2^20 + 1 and 10^7 samples), each
followed by a valid block. Per case it checks (documented in
``piezo_waveform/sequencer.py`` and the nodes' docstrings):

- ``/diagnostics`` from that node counts the kind (values key) and names it in the
  message, at ERROR for a refused block and at least WARN for an accepted one;
- the process is still alive;
- the valid block after it comes out with its own ``first_sample``, and the output
  stream holds exactly the accepted blocks, in order, no more (nothing refused leaks
  through, nothing valid is lost);
- NaN/Inf: the output is finite everywhere (the last finite value is held).

The cases run in three groups: refused blocks only (ERROR-level events), accepted irregular ones
only (WARN level), and every kind mixed on one stream, WARN and ERROR events interleaved.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from graph_helpers import start_executable, stop_process, waveform
from piezo_waveform.ros_glue import samples_of, waveform_qos
from rclpy.qos import QoSProfile, ReliabilityPolicy

from piezo_msgs.msg import Waveform

FS = 63000.0
BLOCK = 1024
START = 200_000  # the stream starts here, so that a restart (> 65536 samples behind) fits above 0
HUGE = 10_000_000  # the 10^7-sample (80 MB) block
HUGE_WAIT_S = 45.0


@dataclasses.dataclass
class Consumer:
    package: str
    executable: str
    name: str
    lifecycle: bool
    input_topic: str
    output_topic: str
    quantity: str
    unit: str
    value: float  # the valid blocks' constant sample value
    nonfinite_key: str
    nonfinite_refused_level: bool  # True: the node reports non-finite input at ERROR (else WARN)
    wrong_quantity: tuple  # (quantity, unit) of a known kind this consumer does not accept
    wrong_unit: tuple
    params: tuple = ()


CONSUMERS = [
    Consumer("piezo_charge_amp", "amplifier", "amplifier", True, "amplifier_input", "drive", "voltage", "V", 1.0,
             "nonfinite_replaced", False, ("charge", "C"), ("voltage", "mV")),
    Consumer("piezo_plant_sim", "tube_sim", "tube_sim", True, "drive", "measured_position", "voltage", "V", 20.0,
             "nonfinite", True, ("position", "um"), ("voltage", "C"),
             ("-p", "hysteresis_enabled:=false", "-p", "sensor_noise_rms:=0.0")),
    Consumer("piezo_feedforward", "feedforward", "feedforward", False, "desired_position", "amplifier_input",
             "position", "um", 1.0, "nonfinite", True, ("voltage", "V"), ("position", "nm"),
             ("-p", "mode:=dc_gain")),
]


class Rogue:
    """The test node as rogue publisher on one consumer's input, watching its output and diagnostics."""

    def __init__(self, test_node, c: Consumer, proc):
        self.t = test_node
        self.c = c
        self.proc = proc
        self.fqn = f"/piezo/{c.name}"
        self.out = test_node.collect(Waveform, c.output_topic)
        self.diag: list[DiagnosticStatus] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        test_node.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos)
        self.pub = test_node.node.create_publisher(Waveform, c.input_topic, waveform_qos())
        self.expected_out: list[int] = []  # first_sample of every block that must come out, in order
        self.next = START
        self.notes: list[str] = []

    def _on_diag(self, arr: DiagnosticArray) -> None:
        self.diag += [s for s in arr.status if s.name.startswith(self.fqn + ":")]

    def count(self, key: str) -> int:
        for s in reversed(self.diag):
            for kv in s.values:
                if kv.key == key:
                    return int(kv.value)
        return 0

    def wait(self, predicate, timeout_s: float) -> bool:
        """Spin until ``predicate()``; stop early if the node died."""
        return self.t.spin_until(lambda: predicate() or self.proc.poll() is not None, timeout_s) and predicate()

    def alive(self) -> None:
        assert self.proc.poll() is None, f"{self.c.name} died (exit code {self.proc.returncode})"

    def send(self, first: int, samples, rate=FS, quantity=None, unit=None) -> None:
        self.pub.publish(waveform(first, samples, rate, quantity or self.c.quantity, unit or self.c.unit))

    def valid(self, first: int | None = None, samples=None) -> Waveform:
        """Send a valid block at ``first`` (default: the expected position); wait for it on the output."""
        first = self.next if first is None else first
        self.send(first, np.full(BLOCK, self.c.value) if samples is None else samples)
        self.next = first + BLOCK
        return self.expect_out(first)

    def expect_out(self, first: int, timeout_s: float = 30.0) -> Waveform:
        self.expected_out.append(first)
        ok = self.wait(lambda: any(m.first_sample == first for m in self.out), timeout_s)
        self.alive()
        assert ok, f"{self.c.name}: block {first} never came out; out: {[m.first_sample for m in self.out][-8:]}"
        msg = next(m for m in self.out if m.first_sample == first)
        assert len(msg.samples) == BLOCK, (first, len(msg.samples))
        assert np.all(np.isfinite(samples_of(msg))), f"non-finite output in block {first}"
        return msg

    def bad(self, key: str, error: bool, send, increment: int | None = None, timeout_s: float = 30.0):
        """Run ``send()``; wait for the diagnostic counting ``key`` and check it."""
        before = self.count(key)
        n_diag = len(self.diag)
        send()

        def seen():
            return any(kv.key == key and int(kv.value) > before for s in self.diag[n_diag:] for kv in s.values)

        ok = self.wait(seen, timeout_s)
        self.alive()
        assert ok, f"{self.c.name}: no /diagnostics counting {key!r}; got {[s.message for s in self.diag[n_diag:]]}"
        status = next(s for s in self.diag[n_diag:] if any(kv.key == key and int(kv.value) > before
                                                             for kv in s.values))
        assert status.message.startswith(key), status.message
        if error:  # a refused block (or non-finite samples where the node calls them an error)
            assert status.level == DiagnosticStatus.ERROR, (key, status.level)
        else:
            assert status.level >= DiagnosticStatus.WARN, (key, status.level)
        if increment is not None:
            assert self.count(key) - before == increment, (key, before, self.count(key))
        return status


def start_consumer(test_node, c: Consumer, log_path):
    proc = start_executable(c.package, c.executable, "-p", "wait_for_subscribers:=1", *c.params, log_path=log_path)
    if c.lifecycle:
        test_node.lifecycle().activate(f"/piezo/{c.name}", 60.0)
    return proc


def wait_matched(test_node, rogue: Rogue) -> None:
    assert test_node.spin_until(lambda: rogue.pub.get_subscription_count() >= 1
                                and test_node.node.count_publishers(rogue.c.output_topic) >= 1, 60), \
        f"{rogue.c.name} not discovered"


# ----------------------------------------------------------------------------- the cases
# Each sends one kind of bad block (or a bad pair) followed by a valid block.

def case_nonfinite(r: Rogue) -> None:
    """NaN / +Inf / -Inf scattered and leading, then an all-NaN block: held, the output stays finite."""
    c = r.c
    x = np.full(BLOCK, c.value)
    x[[0, 1, 100, 500, BLOCK - 1]] = [np.nan, np.inf, -np.inf, np.nan, np.inf]
    first = r.next
    r.bad(c.nonfinite_key, c.nonfinite_refused_level, lambda: r.send(first, x), increment=5)
    r.next += BLOCK
    held = r.expect_out(first)
    first = r.next
    r.bad(c.nonfinite_key, c.nonfinite_refused_level, lambda: r.send(first, np.full(BLOCK, np.nan)),
          increment=BLOCK)
    r.next += BLOCK
    all_nan = r.expect_out(first)
    after = r.valid()
    if c.name == "amplifier":
        # Constant 1 V input, gain 20 (Table 1): the held input gives the settled output exactly.
        for m in (held, all_nan, after):
            assert np.allclose(samples_of(m), 20.0, rtol=1e-6), (m.first_sample, samples_of(m).min(),
                                                                  samples_of(m).max())
    else:
        # Held at the last finite value: no excursion beyond what the valid blocks gave.
        prev = np.concatenate([samples_of(m) for m in r.out[:2]])
        bound = 2 * np.max(np.abs(prev)) + 1e-3
        for m in (held, all_nan, after):
            assert np.max(np.abs(samples_of(m))) < bound, (m.first_sample, np.max(np.abs(samples_of(m))), bound)


def case_bad_rate(r: Rogue) -> None:
    r.bad("bad_rate", True, lambda: r.send(r.next, np.full(BLOCK, r.c.value), rate=50000.0), increment=1)
    r.valid()
    r.bad("bad_rate", True, lambda: r.send(r.next, np.full(BLOCK, r.c.value), rate=float("nan")), increment=1)
    r.valid()


def case_bad_kind(r: Rogue) -> None:
    c = r.c
    r.bad("bad_kind", True, lambda: r.send(r.next, np.full(BLOCK, c.value), quantity=c.wrong_quantity[0],
                                             unit=c.wrong_quantity[1]), increment=1)
    r.valid()
    r.bad("bad_kind", True, lambda: r.send(r.next, np.full(BLOCK, c.value), quantity=c.wrong_unit[0],
                                             unit=c.wrong_unit[1]), increment=1)
    r.valid()


def case_duplicate(r: Rogue) -> None:
    last = r.next - BLOCK
    r.bad("duplicate", True, lambda: r.send(last, np.full(BLOCK, r.c.value)), increment=1)
    r.valid()


def case_reordered(r: Rogue) -> None:
    """B before A: B is a gap (accepted, it comes out); A then arrives after a later block and is
    refused as a duplicate; the stream goes on after B."""
    a, b = r.next, r.next + BLOCK
    r.bad("gap", False, lambda: r.send(b, np.full(BLOCK, r.c.value)), increment=1)
    r.expect_out(b)
    r.bad("duplicate", True, lambda: r.send(a, np.full(BLOCK, r.c.value)), increment=1)
    r.next = b + BLOCK
    r.valid()


def case_overlap(r: Rogue) -> None:
    """Starts 100 samples back: the head is dropped, the tail comes out at the expected position."""
    first = r.next
    r.bad("overlap", False, lambda: r.send(first - 100, np.full(BLOCK + 100, r.c.value)), increment=1)
    r.next = first + BLOCK
    r.expect_out(first)
    r.valid()


def case_gap(r: Rogue) -> None:
    """5000 samples never arrive: reported, the stream resumes at the new first_sample."""
    first = r.next + 5000
    r.bad("gap", False, lambda: r.send(first, np.full(BLOCK, r.c.value)), increment=1)
    r.next = first + BLOCK
    r.expect_out(first)
    r.valid()


def case_restart(r: Rogue) -> None:
    """Far behind (> resync_samples): a producer restart, accepted; the stream resynchronises there."""
    first = START - 100_000
    r.bad("restart", False, lambda: r.send(first, np.full(BLOCK, r.c.value)), increment=1)
    r.next = first + BLOCK
    r.expect_out(first)
    r.valid()


def case_empty(r: Rogue) -> None:
    r.bad("empty", True, lambda: r.send(r.next, np.zeros(0)), increment=1)
    r.valid()


def case_oversize(r: Rogue) -> None:
    """max_block_samples (2^20) + 1 samples: refused."""
    r.bad("oversize", True, lambda: r.send(r.next, np.full((1 << 20) + 1, r.c.value)), increment=1)
    r.valid()


def case_huge(r: Rogue) -> None:
    """The 10^7-sample (80 MB) block: refused as oversize if the transport delivers it in time."""
    t0 = time.monotonic()
    before = r.count("oversize")
    r.send(r.next, np.full(HUGE, r.c.value))
    delivered = r.wait(lambda: r.count("oversize") > before, HUGE_WAIT_S)
    r.alive()
    if delivered:
        assert r.count("oversize") == before + 1
        status = next(s for s in reversed(r.diag) if s.message.startswith("oversize"))
        assert status.level == DiagnosticStatus.ERROR
        assert f"{HUGE} samples" in status.message, status.message
        r.notes.append(f"10^7-sample block refused {time.monotonic() - t0:.1f} s after publishing")
    else:  # the transport did not deliver 80 MB in time: the node must still be fine
        r.notes.append(f"10^7-sample block not delivered within {HUGE_WAIT_S} s")
    r.valid()
    r.valid()


def run_cases(test_node, c: Consumer, tmp_path, cases) -> list[str]:
    proc = start_consumer(test_node, c, tmp_path / f"{c.name}.log")
    try:
        r = Rogue(test_node, c, proc)
        wait_matched(test_node, r)
        r.valid()  # first
        r.valid()
        for case in cases:
            case(r)
        # Everything accepted came out exactly once, in order; nothing refused came out.
        test_node.spin_for(0.5)
        r.alive()
        assert [m.first_sample for m in r.out] == r.expected_out
        assert all(np.all(np.isfinite(samples_of(m))) for m in r.out)
        assert all(len(m.samples) == BLOCK for m in r.out)
        for note in r.notes:
            print(f"{c.name}: {note}")
        return r.notes
    finally:
        stop_process(proc)


IDS = [c.name for c in CONSUMERS]


@pytest.mark.parametrize("c", CONSUMERS, ids=IDS)
def test_refused_blocks_are_diagnosed_and_no_valid_block_is_lost(test_node, tmp_path, c):
    # Only ERROR-level events in this stream.
    cases = [case_bad_rate, case_bad_kind, case_duplicate, case_empty, case_oversize, case_huge]
    if c.nonfinite_refused_level:
        cases.insert(0, case_nonfinite)
    run_cases(test_node, c, tmp_path, cases)


@pytest.mark.parametrize("c", CONSUMERS, ids=IDS)
def test_irregular_but_accepted_blocks_are_diagnosed_and_resumed(test_node, tmp_path, c):
    # Only WARN-level events in this stream.
    cases = [case_overlap, case_gap, case_restart]
    if not c.nonfinite_refused_level:
        cases.insert(0, case_nonfinite)
    run_cases(test_node, c, tmp_path, cases)


@pytest.mark.parametrize("c", CONSUMERS, ids=IDS)
def test_mixed_bad_blocks_in_one_stream(test_node, tmp_path, c):
    """Every kind on one stream, WARN events followed by ERROR ones (the reordered pair: gap then duplicate).
    The node must survive and lose nothing."""
    run_cases(test_node, c, tmp_path, [case_nonfinite, case_gap, case_duplicate, case_reordered, case_bad_rate,
                                       case_overlap, case_bad_kind, case_restart, case_empty, case_oversize])


def test_tube_sim_refused_quantity_switch_at_a_gap_loses_no_later_block(test_node, tmp_path):
    c = CONSUMERS[1]
    proc = start_consumer(test_node, c, tmp_path / "tube_sim.log")
    try:
        r = Rogue(test_node, c, proc)
        wait_matched(test_node, r)
        r.valid()
        r.valid()
        # Charge after a voltage stream, 5000 samples ahead: refused as bad_kind (the stream's quantity
        # cannot change). The valid voltage block at the expected position must still come out.
        ahead = r.next + 5000
        r.bad("bad_kind", True, lambda: r.send(ahead, np.full(BLOCK, 1e-6), quantity="charge", unit="C"),
              increment=1)
        # The valid voltage block at the expected position must come out, not be taken for a duplicate.
        first = r.next
        dup = r.count("duplicate")
        r.send(first, np.full(BLOCK, c.value))
        r.wait(lambda: any(m.first_sample == first for m in r.out) or r.count("duplicate") > dup, 30)
        r.alive()
        assert r.count("duplicate") == dup, "the valid block after the refused one was dropped as a duplicate"
        r.next = first + BLOCK
        r.expect_out(first)
        r.valid()
        assert [m.first_sample for m in r.out] == r.expected_out
    finally:
        stop_process(proc)
