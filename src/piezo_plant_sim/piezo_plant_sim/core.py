"""The simulated hardware side as streams (pure): the tube behind a DAQ, and the DAQ's output FIFO.

:class:`TubeSimCore` is what the ``tube_sim`` node runs: the block intake of ``piezo_waveform``
(sequence checks, NaN held, reported), one drive quantity per stream, and the plant of
``piezo_model`` (hysteresis, the truth's dynamics, the sensor) built from the node's parameters.

:class:`DaqFifo` is the output FIFO of a DAQ whose sample clock runs on wall time; ``tube_sim``
uses it in real-time mode. Real time means now: the clock never waits for data and never plays
the past.

- The clock starts when ``prefill_samples`` contiguous samples are queued, at the first of them:
  sample index c0 is put out at time t0, index c0 + k at t0 + k / fs.
- Every tick puts out the transfers (``transfer_samples`` each) that are due. Queued samples of a
  transfer are played: simulated, and published as one measured block per contiguous piece, with
  their own indices. Samples that are not queued when due are an **underrun**: the output holds its
  last value for them (the tube keeps moving under the held drive), nothing is published for them,
  and they are counted.
- A sample that arrives after its due time is **late**: it is dropped and counted, never played.
  After a stall anywhere upstream the stream therefore returns to its lead as soon as the
  backlog has passed through, and the measured stream shows the gap.
- A block far beyond the FIFO's horizon, or a stream the sequencer calls restarted, re-anchors the
  clock (prefill again): a producer that restarted elsewhere is followed, a lone block with an
  absurd index is dropped when the real stream comes back.
- ``lead_s``: how far the queued data reaches ahead of the clock, the margin against the next stall.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from piezo_model.builders.plant import plant_from_params
from piezo_waveform import ERROR, BlockIntake, BlockSequencer

__all__ = ["DaqFifo", "Transfer", "TubeSimCore"]

UNIT_FOR_QUANTITY = {"voltage": "V", "charge": "C"}


class TubeSimCore:
    """Tube + sensor behind a drive stream (one drive quantity per stream).

    Parameters
    ----------
    params : dict
        The tube_sim node's parameters (``piezo_model.parameters.TUBE_SIM``).
    report : callable, optional
        ``report(kind, detail, level, count)``.

    """

    def __init__(self, params: dict, report=None):
        self.params = dict(params)
        self.report = report or (lambda kind, detail, level, count: None)
        self.sample_rate_hz = float(self.params["sample_rate_hz"])
        self.plant = plant_from_params(self.params)
        self.intake = BlockIntake(BlockSequencer(self.sample_rate_hz, {q: {u} for q, u in UNIT_FOR_QUANTITY.items()},
                                                 max_block_samples=self.params["max_block_samples"]),
                                  self.report)
        self.quantity: str | None = None
        self.last_drive = 0.0
        self.clamped_total = 0

    def accept(self, first_sample: int, samples, sample_rate: float, quantity: str, unit: str):
        """Check one drive block; ``Accepted`` (NaN held) or None. The stream's quantity is fixed by its first block."""
        if self.quantity is not None and quantity != self.quantity and quantity in UNIT_FOR_QUANTITY:
            # Refused before the sequencer sees it, so the expected position is untouched.
            self.report("bad_kind", f"block at {first_sample} is {quantity}, the stream is {self.quantity}", ERROR, 1)
            return None
        accepted = self.intake.accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is not None:
            self.quantity = quantity
        return accepted

    def simulate(self, drive) -> np.ndarray:
        """Drive samples -> measured position [um] (absurd drive values clamped first, and reported)."""
        return self.simulate_with_truth(drive)[1]

    def simulate_with_truth(self, drive) -> tuple[np.ndarray, np.ndarray]:
        """Drive samples -> (true position, measured position) [um]; absurd drive values clamped and reported.

        The true position is the tube's output before the sensor (noise, optional low-pass, ADC):
        the simulation's ground truth, which a real rig never sees. It costs nothing to have, since
        the measured position is computed from it either way; these are the steps of
        ``piezo_model.builders.plant.Plant.process``, split so the intermediate is kept.
        """
        drive = np.asarray(drive, dtype=float)
        plant = self.plant
        lim = plant.drive_limits[self.quantity]
        clamped = int(np.count_nonzero(np.abs(drive) > lim))
        clipped = np.clip(drive, -lim, lim) if clamped else drive
        true = plant.tubes[self.quantity].process(clipped)
        measured = plant.sensor.process(true)
        if clamped:
            self.clamped_total += clamped
            lim = self.plant.drive_limits[self.quantity]
            self.report("drive_clamped", f"{clamped} drive samples beyond the plausible +-{lim:g} "
                        f"{UNIT_FOR_QUANTITY[self.quantity]} clamped ({self.clamped_total} so far)", ERROR, clamped)
        if len(drive):
            self.last_drive = float(drive[-1])
        return true, measured

    def hold(self, n_samples: int) -> None:
        """An underrun: the DAQ holds its last output for ``n_samples``; the tube moves, nothing is measured."""
        if self.quantity is not None and n_samples > 0:
            self.simulate(np.full(int(n_samples), self.last_drive))


class Transfer:
    """One transfer of the DAQ FIFO: what to play (pieces with their indices) and what was held."""

    __slots__ = ("first_sample", "n_samples", "pieces", "held")

    def __init__(self, first_sample: int, n_samples: int):
        self.first_sample = int(first_sample)
        self.n_samples = int(n_samples)
        self.pieces: list[tuple[int, np.ndarray]] = []
        self.held = 0

    def segments(self):
        """``(first, samples)`` for played pieces and ``(first, held_count)`` for held stretches, in order."""
        pos = self.first_sample
        for first, data in self.pieces:
            if first > pos:
                yield pos, first - pos
            yield first, data
            pos = first + len(data)
        end = self.first_sample + self.n_samples
        if pos < end:
            yield pos, end - pos


class DaqFifo:
    """Output FIFO on a wall-time sample clock (see the module notes). Time is passed in, for tests.

    Parameters
    ----------
    sample_rate_hz : float
    transfer_samples : int
        Samples put out per transfer (the DAQ's transfer size; one measured block each).
    prefill_samples : int
        Contiguous samples queued before the clock starts.
    capacity_samples : int
        FIFO size; also the horizon beyond which a block re-anchors the clock.
    early_fraction : float
        A transfer may be taken this fraction of a transfer before it is due, so that a timer
        tick a hair early does not skip a period.

    """

    def __init__(self, sample_rate_hz: float, transfer_samples: int, prefill_samples: int, capacity_samples: int,
                 early_fraction: float = 0.25):
        self.fs = float(sample_rate_hz)
        self.transfer = int(transfer_samples)
        self.prefill = int(prefill_samples)
        self.capacity = max(int(capacity_samples), self.prefill + self.transfer)
        self.early = float(early_fraction) * self.transfer
        self.counts: Counter = Counter()
        self._reset_clock()

    def _reset_clock(self) -> None:
        self.queue: list[list] = []      # [first, samples] segments, sorted, non-overlapping
        self.queued_samples = 0
        self.t0: float | None = None
        self.c0 = 0
        self.out_pos: int | None = None  # next sample index the DAQ puts out

    # ------------------------------------------------------------------ state
    @property
    def running(self) -> bool:
        return self.t0 is not None

    def clock(self, now: float) -> float:
        """Sample index being put out at ``now`` (fractional); None-safe only while running."""
        return self.c0 + (now - self.t0) * self.fs

    def lead_s(self, now: float) -> float | None:
        """How far the contiguous queued data reaches beyond the clock [s] (None before the clock runs)."""
        if not self.running:
            return None
        end = self.out_pos
        for first, data in self.queue:
            if first > end:
                break
            end = max(end, first + len(data))
        return (end - self.clock(now)) / self.fs

    def restart(self) -> None:
        """Forget the clock and the queue (the stream restarted elsewhere): prefill again."""
        dropped = self.queued_samples
        if dropped:
            self.counts["restart_discarded_samples"] += dropped
        self.counts["restarts"] += 1
        self._reset_clock()

    # ------------------------------------------------------------------ input
    def push(self, first_sample: int, samples: np.ndarray, now: float) -> str:
        """Queue one accepted block; returns ``queued``, ``late``, ``overflow`` or ``reanchored``."""
        first, data = int(first_sample), np.asarray(samples, dtype=float)
        verdict = "queued"
        if self.running:
            clock = self.clock(now)
            if first > clock + self.capacity:
                self.restart()
                verdict = "reanchored"
            else:
                cut = int(max(0, min(len(data), self.out_pos - first)))
                if cut:  # due (or played) already: never played late
                    self.counts["late_samples"] += cut
                    self.counts["late_blocks"] += 1
                    first, data = first + cut, data[cut:]
                    verdict = "late"
                    if not len(data):
                        return verdict
        if self.queued_samples + len(data) > self.capacity:
            self.counts["overflow_samples"] += len(data)
            self.counts["overflow_blocks"] += 1
            return "overflow"
        self._insert(first, data)
        if not self.running:
            self._try_start(now)
        return verdict

    def _insert(self, first: int, data: np.ndarray) -> None:
        # Keep segments sorted and non-overlapping (the sequencer already dropped repeats).
        for seg in self.queue:
            a, d = seg
            if first < a + len(d) and first + len(data) > a:
                lo, hi = max(first, a), min(first + len(data), a + len(d))
                # Trim the overlap from the new block's side that lies inside the old one.
                if lo == first:
                    data = data[hi - first:]
                    first = hi
                else:
                    data = data[: lo - first]
                if not len(data):
                    return
        self.queue.append([first, data])
        self.queue.sort(key=lambda s: s[0])
        self.queued_samples += len(data)

    def _try_start(self, now: float) -> None:
        # The first contiguous run of at least prefill samples starts the clock at its first index.
        run_first, run_end = None, None
        for first, data in self.queue:
            if run_end is None or first != run_end:
                run_first, run_end = first, first + len(data)
            else:
                run_end += len(data)
            if run_end - run_first >= self.prefill:
                dropped = [s for s in self.queue if s[0] < run_first]
                for s in dropped:
                    self.counts["late_samples"] += len(s[1])
                    self.counts["late_blocks"] += 1
                    self.queued_samples -= len(s[1])
                self.queue = [s for s in self.queue if s[0] >= run_first]
                self.t0, self.c0, self.out_pos = float(now), int(run_first), int(run_first)
                return

    # ------------------------------------------------------------------ output
    def due(self, now: float) -> list[Transfer]:
        """Transfers due at ``now``, each with its played pieces and held count; the queue moves on."""
        if not self.running:
            return []
        out = []
        clock = self.clock(now)
        while self.out_pos + self.transfer <= clock + self.early:
            a, b = self.out_pos, self.out_pos + self.transfer
            tr = Transfer(a, self.transfer)
            # Anything queued before a is late: dropped.
            while self.queue and self.queue[0][0] + len(self.queue[0][1]) <= a:
                first, data = self.queue.pop(0)
                self.queued_samples -= len(data)
                self.counts["late_samples"] += len(data)
                self.counts["late_blocks"] += 1
            while self.queue and self.queue[0][0] < b:
                first, data = self.queue[0]
                if first < a:
                    late = a - first
                    self.counts["late_samples"] += late
                    self.queued_samples -= late
                    data, first = data[late:], a
                take = min(len(data), b - first)
                tr.pieces.append((first, data[:take]))
                self.queued_samples -= take
                if take < len(data):
                    self.queue[0] = [first + take, data[take:]]
                else:
                    self.queue.pop(0)
            played = sum(len(d) for _, d in tr.pieces)
            tr.held = self.transfer - played
            if tr.held:
                self.counts["underrun_samples"] += tr.held
                self.counts["underruns"] += 1
            self.counts["played_samples"] += played
            self.out_pos = b
            out.append(tr)
        return out
