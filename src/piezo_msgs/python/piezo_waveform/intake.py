"""Accepting a block: the sequence check, its report, and what is done to the samples.

Every consumer of a waveform stream passes each block through one :class:`BlockIntake`:

1. :class:`~piezo_waveform.sequencer.BlockSequencer` classifies it (gap, restart, duplicate, ...);
   anything but ``ok``/``first`` is reported (WARN if the block is used, ERROR if refused), and
   the samples a gap leaves out are counted (``missing_samples``);
2. the head of an overlapping block is dropped;
3. optionally, NaN/Inf samples are held at the last finite value (:func:`hold_last_finite`) and
   counted: a NaN never reaches a stateful model or an amplifier;
4. optionally, samples beyond a plausible range are clamped and counted, so that one absurd
   finite block cannot drive a filter state to overflow.

Reports go to a callable ``report(kind, detail, level, count)``; the nodes pass their
``DiagnosticsReporter.event``, so each case appears on ``/diagnostics`` with a count. A DAQ
driver that replaces the emulators uses exactly this class.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from piezo_waveform.hold import hold_last_finite
from piezo_waveform.sequencer import BlockSequencer, BlockVerdict

__all__ = ["ERROR", "OK", "WARN", "Accepted", "BlockIntake"]

#: Levels of diagnostic_msgs/DiagnosticStatus (as plain ints: this module does not import ROS).
OK, WARN, ERROR = 0, 1, 2

Report = Callable[[str, str, int, int], None]


@dataclasses.dataclass(frozen=True)
class Accepted:
    """A block that passed the intake: its samples from ``first_sample`` on, ready to use."""

    first_sample: int
    samples: np.ndarray
    verdict: BlockVerdict
    nonfinite: int = 0
    clamped: int = 0


class BlockIntake:
    """Sequence check, report and sample repair of one input stream.

    Parameters
    ----------
    sequencer : BlockSequencer
        The stream's sequencer (rate, accepted kinds, block size, resync distance).
    report : callable, optional
        ``report(kind, detail, level, count)`` for every event.
    stream : str
        Prefix of the event kinds (``measured`` gives ``measured_gap``); '' for none.
    hold_nonfinite : bool
        Hold NaN/Inf at the last finite value (else they pass, for consumers that count them as missing).
    limit : float, optional
        Clamp samples to +-limit (a plausible physical range); None for no clamp.

    """

    def __init__(self, sequencer: BlockSequencer, report: Report | None = None, stream: str = "",
                 hold_nonfinite: bool = True, limit: float | None = None):
        self.sequencer = sequencer
        self.report = report or (lambda kind, detail, level, count: None)
        self.prefix = f"{stream}_" if stream else ""
        self.hold_nonfinite = bool(hold_nonfinite)
        self.limit = None if limit is None else float(limit)
        self.last_finite = 0.0
        self.nonfinite_total = 0
        self.clamped_total = 0

    @property
    def _one_pass(self) -> bool:
        # Hold and a finite clamp together: one comparison finds a block that needs neither.
        return self.hold_nonfinite and self.limit is not None and math.isfinite(self.limit)

    @property
    def expected(self) -> int | None:
        """The next expected first_sample (None before the first block)."""
        return self.sequencer.expected

    def reset(self) -> None:
        """Forget the stream position (the next block is ``first``); the held value stays."""
        self.sequencer.reset()

    def accept(self, first_sample: int, samples, sample_rate: float, quantity: str = "",
               unit: str = "") -> Accepted | None:
        """Check one block; the usable samples, or None if the block is refused."""
        data = np.asarray(samples, dtype=float)
        verdict = self.sequencer.check(first_sample, len(data), sample_rate, quantity, unit)
        if verdict.kind == "gap":
            # Lost blocks, whatever lost them (a dead producer, a reader's overflowing history):
            # their samples are counted, the gap itself is reported next.
            self.report(self.prefix + "missing_samples", f"{verdict.missing} samples before block {first_sample} "
                        f"never arrived ({self.sequencer.samples_missing} so far)", WARN, verdict.missing)
        if verdict.kind not in ("ok", "first"):
            self.report(self.prefix + verdict.kind, verdict.detail, WARN if verdict.accept else ERROR, 1)
        if not verdict.accept:
            return None
        first = int(first_sample) + verdict.skip
        data = data[verdict.skip:]
        nonfinite = clamped = 0
        if self._one_pass and data.ndim == 1 and len(data) \
                and np.count_nonzero(np.abs(data) <= self.limit) == len(data):
            # Every sample finite and within the limit (NaN fails the comparison): nothing to hold
            # or clamp, one pass instead of two.
            self.last_finite = float(data[-1])
            return Accepted(first, data, verdict)
        if self.hold_nonfinite:
            data, nonfinite, self.last_finite = hold_last_finite(data, self.last_finite)
            if nonfinite:
                self.nonfinite_total += nonfinite
                self.report(self.prefix + "nonfinite", f"{nonfinite} non-finite samples in block {first} held at "
                            f"the last finite value ({self.nonfinite_total} so far)", ERROR, nonfinite)
        if self.limit is not None:
            over = np.abs(data) > self.limit
            clamped = int(np.count_nonzero(over))
            if clamped:
                data = np.clip(data, -self.limit, self.limit)
                self.clamped_total += clamped
                self.report(self.prefix + "clamped", f"{clamped} samples in block {first} beyond the plausible "
                            f"+-{self.limit:g} clamped ({self.clamped_total} so far)", ERROR, clamped)
        return Accepted(first, data, verdict, nonfinite, clamped)
