"""Checks of a ``Waveform`` block stream: contiguity by ``first_sample`` and metadata.

Every node that consumes a waveform passes each block's header through
:class:`BlockSequencer` before touching its samples. The rules (also in the README):

=============  ===========================================================  ========
kind           condition                                                    accepted
=============  ===========================================================  ========
``ok``         ``first_sample`` is the expected one                          yes
``first``      the first block seen (or after :meth:`BlockSequencer.reset`)   yes
``gap``        ``first_sample`` is ahead: ``missing`` samples never came     yes
``restart``    it is behind by more than ``resync_samples``: the producer    yes
               restarted; the stream resynchronises there
``overlap``    it starts behind but ends ahead: the already-seen head is     yes, tail
               dropped (``skip`` samples), the new tail is used
``duplicate``  it lies wholly within what was already seen (a repeat, or a    no
               block that arrives after a later one)
``empty``      no samples                                                   no
``oversize``   more than ``max_block_samples`` samples                       no
``index_range`` it ends beyond ``MAX_SAMPLE_INDEX`` (2^63): the uint64 index  no
               would leave the range where index arithmetic is defined
``bad_rate``   ``sample_rate`` differs from the stream's                     no
``bad_kind``   ``quantity`` or ``unit`` is not one the consumer accepts       no
=============  ===========================================================  ========

A rejected block leaves the expected position unchanged, so nothing after it is lost.

Indices are uint64 on the wire; every index a node computes (a block's end, the next expected
sample, a ramp appended after the last block) stays below 2^64 because accepted blocks end at or
below ``MAX_SAMPLE_INDEX`` = 2^63.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

__all__ = ["MAX_SAMPLE_INDEX", "BlockSequencer", "BlockVerdict"]

#: One past the last sample index an accepted block may cover.
MAX_SAMPLE_INDEX = 1 << 63


@dataclasses.dataclass(frozen=True)
class BlockVerdict:
    """What to do with one block.

    Attributes
    ----------
    accept : bool
        Use the block (from sample ``skip`` on).
    kind : str
        One of the kinds in the module docstring.
    detail : str
        Human-readable reason, for logs and ``/diagnostics``.
    skip : int
        Leading samples to drop (``overlap``), else 0.
    missing : int
        Samples that never arrived before this block (``gap``), else 0.

    """

    accept: bool
    kind: str
    detail: str = ""
    skip: int = 0
    missing: int = 0


#: The verdict of every block that comes where expected (shared: a verdict is immutable).
_OK = BlockVerdict(True, "ok")


class BlockSequencer:
    """Tracks the expected next ``first_sample`` of one stream and classifies blocks.

    Parameters
    ----------
    sample_rate : float or None
        Required sample rate in Hz; ``None`` adopts the first block's.
    accepted : dict[str, set[str]] or None
        Accepted ``quantity -> units``; ``None`` accepts anything.
    max_block_samples : int
        Larger blocks are refused (protects memory and real-time deadlines).
    resync_samples : int
        A block further behind than this is taken as a producer restart.

    """

    def __init__(self, sample_rate: float | None = None, accepted: dict | None = None,
                 max_block_samples: int = 1 << 20, resync_samples: int = 1 << 16):
        if sample_rate is not None and not sample_rate > 0:
            raise ValueError("sample_rate must be positive")
        self.sample_rate = sample_rate
        self.accepted = {q: set(u) for q, u in accepted.items()} if accepted else None
        self.max_block_samples = int(max_block_samples)
        self.resync_samples = int(resync_samples)
        self.expected: int | None = None
        self.counts: Counter = Counter()
        self.samples_missing = 0

    def reset(self) -> None:
        """Forget the position (e.g. on lifecycle deactivate); the next block is ``first``."""
        self.expected = None

    def check(self, first_sample: int, n_samples: int, sample_rate: float,
              quantity: str = "", unit: str = "") -> BlockVerdict:
        """Classify a block and, if accepted, advance the expected position."""
        verdict = self._classify(int(first_sample), int(n_samples), float(sample_rate), quantity, unit)
        self.counts[verdict.kind] += 1
        if verdict.accept:
            self.expected = int(first_sample) + int(n_samples)
            self.samples_missing += verdict.missing
        return verdict

    def _classify(self, first: int, n: int, rate: float, quantity: str, unit: str) -> BlockVerdict:
        if n <= 0:
            return BlockVerdict(False, "empty", f"block at {first} has no samples")
        if n > self.max_block_samples:
            return BlockVerdict(False, "oversize", f"block at {first} has {n} samples, more than "
                                f"max_block_samples={self.max_block_samples}")
        if first < 0 or first + n > MAX_SAMPLE_INDEX:
            return BlockVerdict(False, "index_range", f"block at {first} with {n} samples ends beyond sample "
                                f"{MAX_SAMPLE_INDEX} (2^63), where index arithmetic stops")
        if not rate > 0 or (self.sample_rate is not None and abs(rate - self.sample_rate) > 1e-9 * self.sample_rate):
            return BlockVerdict(False, "bad_rate",
                                f"block at {first}: sample_rate {rate} Hz, expected {self.sample_rate} Hz")
        if self.accepted is not None and unit not in self.accepted.get(quantity, ()):
            wanted = ", ".join(f"{q} [{'/'.join(sorted(u))}]" for q, u in self.accepted.items())
            return BlockVerdict(False, "bad_kind", f"block at {first}: {quantity!r} in {unit!r}, expected {wanted}")
        if self.sample_rate is None:
            self.sample_rate = rate
        if self.expected is None:
            return BlockVerdict(True, "first", f"stream starts at sample {first}")
        exp = self.expected
        if first == exp:
            return _OK
        if first > exp:
            return BlockVerdict(True, "gap", f"samples {exp}..{first - 1} never arrived ({first - exp} samples)",
                                missing=first - exp)
        if exp - first > self.resync_samples and first + n <= exp:
            return BlockVerdict(True, "restart", f"stream restarted at sample {first} (expected {exp})")
        if first + n <= exp:
            return BlockVerdict(False, "duplicate",
                                f"block {first}..{first + n - 1} was already received (next expected {exp})")
        return BlockVerdict(True, "overlap", f"block at {first} overlaps {exp - first} samples already received; "
                            "its head is dropped", skip=exp - first)
