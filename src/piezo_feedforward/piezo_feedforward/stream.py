"""The feedforward on a live stream: block in, block out, with run-time re-tuning.

:class:`FeedforwardStream` wraps :class:`~piezo_feedforward.inverse.StreamingInverse`
(two-sided FIR by overlap-save, output index = input index) and adds what a node needs:

- non-finite input samples are held at the last finite value (and counted), so a NaN
  never reaches the amplifier;
- :meth:`FeedforwardStream.switch` installs a new filter (new mode, Q or R) at a block
  boundary: the new filter is primed with the recent input history so its output is
  already in steady state, then the output cross-fades from old to new over
  ``crossfade_samples`` with a raised cosine. The cross-fade adds at most
  ``pi / 2 * max|u_old - u_new| / crossfade_samples`` to the per-sample step.
- :meth:`FeedforwardStream.restart` starts again at a new sample index after a gap (the
  outputs still waiting for preview samples that will never come are dropped).

Pure numpy: no rclpy.
"""

from __future__ import annotations

import numpy as np

from piezo_feedforward.inverse import InverseFIR, StreamingInverse
from piezo_feedforward.lti_model import load_model

__all__ = ["MODES", "FeedforwardStream", "design"]

MODES = ("dc_gain", "exact_inverse", "optimal_inverse")


def design(p: dict) -> tuple[InverseFIR, object]:
    """The FIR the feedforward node's parameters ``p`` describe, and the model G.

    Raises ValueError with a reason for an unknown mode, a missing model or bad weights.
    """
    if p["mode"] not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {p['mode']!r}")
    model = load_model(p["model_file"])
    weights = {}
    if p["mode"] == "optimal_inverse":
        weights = dict(error_weight_q=p["error_weight_q"], input_weight_r=p["input_weight_r"],
                       r_corner_hz=p["r_corner_hz"], r_order=p["r_order"])
    fir = InverseFIR(model, p["sample_rate_hz"], mode=p["mode"],
                     preview_samples=None if p["preview_samples"] < 0 else p["preview_samples"],
                     tail_samples=None if p["tail_samples"] < 0 else p["tail_samples"], **weights)
    return fir, model




class _Pending:
    """Output samples computed but not yet emitted, indexed by sample."""

    def __init__(self, first: int):
        self.first = first
        self.data = np.zeros(0)

    @property
    def end(self) -> int:
        return self.first + len(self.data)

    def add(self, first: int, values: np.ndarray) -> None:
        values = np.asarray(values, float)
        if first < self.end:  # the head was already emitted (or skipped): drop it
            values = values[self.end - first:]
            first = self.end
        if len(values) == 0:
            return
        if first != self.end:
            raise RuntimeError(f"non-contiguous output: {first} after {self.end}")
        self.data = np.concatenate([self.data, values]) if len(self.data) else values

    def take(self, first: int, n: int) -> np.ndarray:
        out = self.data[first - self.first: first - self.first + n]
        keep = first + n - self.first
        self.first, self.data = first + n, self.data[keep:]
        return out

    def drop_before(self, index: int) -> None:
        if index > self.first:
            self.data = self.data[index - self.first:]
            self.first = index


class FeedforwardStream:
    """Streams u = H y_d block by block; output sample n is aligned with input sample n.

    Parameters
    ----------
    fir : InverseFIR
        The filter (any mode; dc_gain is a single tap).
    segment_samples : int
        Internal FFT segment, normally the block size.
    start_sample : int
        Index of the first input sample.
    crossfade_samples : int
        Length of the raised-cosine cross-fade used by :meth:`switch`.
    history_samples : int
        Input history kept for priming a new filter; a filter whose causal tail is
        longer than this starts with a (cross-faded) transient.

    """

    def __init__(self, fir: InverseFIR, segment_samples: int = 1024, start_sample: int = 0,
                 crossfade_samples: int = 630, history_samples: int = 1 << 16):
        if crossfade_samples < 1:
            raise ValueError("crossfade_samples must be >= 1")
        self.segment_samples = int(segment_samples)
        self.crossfade_samples = int(crossfade_samples)
        self.history_samples = int(history_samples)
        self.nonfinite_replaced = 0
        self.fir = fir
        self._last_finite = None
        self._install(fir, start_sample)

    def _install(self, fir: InverseFIR, start_sample: int) -> None:
        self.fir = fir
        self._streamer = StreamingInverse(fir, self.segment_samples, start_sample)
        self._pending = _Pending(start_sample)
        self._next_out = int(start_sample)
        self._next_in = int(start_sample)
        self._history = np.zeros(0)
        self._old = None

    @property
    def latency_samples(self) -> int:
        """Preview of the current filter: u[n] leaves once y_d[n + preview] has arrived."""
        return self.fir.preview_samples

    @property
    def next_input_sample(self) -> int:
        return self._next_in

    def restart(self, start_sample: int) -> None:
        """Start again at ``start_sample`` (after a gap); pending outputs are dropped."""
        self._install(self.fir, start_sample)

    def _clean(self, block) -> np.ndarray:
        x = np.array(block, dtype=float)
        bad = ~np.isfinite(x)
        if bad.any():
            self.nonfinite_replaced += int(bad.sum())
            last = self._last_finite if self._last_finite is not None else 0.0
            for i in np.flatnonzero(bad):  # hold the last finite value
                x[i] = x[i - 1] if i > 0 else last
        if len(x):
            self._last_finite = float(x[-1])
        return x

    def _history_keep(self) -> int:
        taps = [self.fir] + ([self._old[0].fir] if self._old else [])
        return max(self.history_samples,
                   max(f.tail_samples + f.preview_samples for f in taps) + 4 * self.segment_samples)

    def push(self, block) -> tuple[int, np.ndarray]:
        """Feed contiguous input; return ``(first_sample, u)`` of the outputs now complete."""
        x = self._clean(block)
        self._history = np.concatenate([self._history, x])
        self._next_in += len(x)
        keep = self._history_keep()
        if len(self._history) > keep:
            self._history = self._history[-keep:]
        new = self._streamer.push(x)
        self._pending.add(self._streamer.first_output_sample, new)
        if self._old is not None:
            old_streamer, old_pending, fade_start = self._old
            old_out = old_streamer.push(x)
            old_pending.add(old_streamer.first_output_sample, old_out)
            end = min(self._pending.end, old_pending.end)
            n = max(0, end - self._next_out)
            first = self._next_out
            u_new = self._pending.take(first, n)
            u_old = old_pending.take(first, n)
            k = np.arange(first, first + n) - fade_start
            w = 0.5 - 0.5 * np.cos(np.pi * np.clip((k + 1) / self.crossfade_samples, 0.0, 1.0))
            out = w * u_new + (1.0 - w) * u_old
            if n and k[-1] + 1 >= self.crossfade_samples:
                self._old = None
        else:
            first = self._next_out
            n = max(0, self._pending.end - first)
            out = self._pending.take(first, n)
        self._next_out = first + len(out)
        return first, out

    def switch(self, fir: InverseFIR) -> None:
        """Install a new filter at the current block boundary (cross-faded, see module notes)."""
        if self._old is not None:  # a switch during a fade: the fade restarts from the newer filter
            self._old = None
        old = (self._streamer, self._pending, self._next_out)
        # Prime the new filter with history so that its output at _next_out is steady.
        seg = self.segment_samples
        hist_first = self._next_in - len(self._history)
        back = -(-(fir.tail_samples) // seg) * seg
        start = self._next_out - back
        if start < hist_first:  # not enough history (early in the stream): start where it begins
            start = self._next_out - ((self._next_out - hist_first) // seg) * seg
        streamer = StreamingInverse(fir, seg, start)
        pending = _Pending(start)
        primed = self._history[start - hist_first:]
        pending.add(start, streamer.push(primed))
        pending.drop_before(self._next_out)
        self.fir = fir
        self._streamer, self._pending = streamer, pending
        self._old = old
