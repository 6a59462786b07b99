"""The feedforward on a live stream: block in, block out, with run-time re-tuning.

:class:`StreamingInverse` applies the two-sided FIR of ``piezo_model.inverse.InverseFIR`` (the
stable non-causal inverse of eq. 6 or eq. 8) block by block, by uniformly partitioned overlap-save,
with the output indexed like the input: u[n] is aligned with y_d[n].

:class:`FeedforwardStream` wraps it with what a node needs:

- non-finite input samples are held at the last finite value (``piezo_waveform.hold``) and
  counted, so a NaN never reaches the amplifier;
- :meth:`FeedforwardStream.switch` installs a new filter (new mode, Q or R) at a block
  boundary: the new filter is primed with the recent input history so its output is
  already in steady state, then the output cross-fades from old to new over
  ``crossfade_samples`` (``piezo_waveform.fades``). The cross-fade adds at most
  ``pi / 2 * max|u_old - u_new| / crossfade_samples`` to the per-sample step.
- :meth:`FeedforwardStream.restart` starts again at a new sample index after a gap (the
  outputs still waiting for preview samples that will never come are dropped).

Pure numpy/scipy: no rclpy.
"""

from __future__ import annotations

import numpy as np
import scipy.fft
from piezo_model.inverse import InverseFIR
from piezo_waveform.fades import fade_weight
from piezo_waveform.hold import hold_last_finite

__all__ = ["FeedforwardStream", "StreamingInverse"]


class StreamingInverse:
    """Block-by-block two-sided FIR with carried state (uniformly partitioned overlap-save).

    ``push(block)`` appends contiguous input samples y_d and returns the outputs that are now
    complete. u[n] = sum_m h[m] y_d[n - m], m = -preview .. tail, so u[n] needs y_d up to
    n + preview: output lags input by at least the preview. Output index n is aligned with input
    index n (``first_output_sample`` is the index of the first sample the last push returned).
    Before the first input sample, the input is held at that sample's value.

    Output is computed in fixed internal segments of B = ``segment_samples`` outputs, so the
    result is bit-identical whatever the block sizes pushed; outputs are returned in whole
    segments (a push may return nothing). Choose ``segment_samples`` equal to the node's block
    size to add no wall-time delay. The taps are split into P = ceil(taps / B) partitions of B;
    each segment costs one FFT and one inverse FFT of 2B points and P spectral multiply-adds
    over a delay line of the past input spectra (Wefers, *Partitioned convolution algorithms
    for real-time auralization*, 2015), instead of one FFT pair over B + taps points per segment:
    at 200-400 kS/s, where the preview alone is 10-20 k taps, that is several times cheaper.

    Parameters
    ----------
    fir : InverseFIR
    segment_samples : int
        Outputs per internal segment.
    start_sample : int
        Sample index of the first input sample.

    """

    def __init__(self, fir: InverseFIR, segment_samples: int = 1024, start_sample: int = 0):
        if int(segment_samples) != segment_samples or segment_samples < 1:
            raise ValueError(f"segment_samples must be a positive integer, got {segment_samples!r}")
        self.fir = fir
        self.segment_samples = int(segment_samples)
        self._taps = np.asarray(fir.taps, dtype=float)
        seg, n_taps = self.segment_samples, len(self._taps)
        self._partitions = -(-n_taps // seg)
        padded = np.zeros(self._partitions * seg)
        padded[:n_taps] = self._taps
        # H_p = FFT_2B of partition p (taps p B .. p B + B - 1), one row per partition.
        self._taps_spectra = scipy.fft.rfft(padded.reshape(self._partitions, seg), 2 * seg, axis=1)
        self.reset(start_sample)

    def reset(self, start_sample: int = 0) -> None:
        """Forget all input; the next push starts at ``start_sample`` (held before it)."""
        seg, p = self.segment_samples, self._partitions
        self._pending = np.zeros(0)              # input not yet forming a whole segment
        self._previous = np.zeros(seg)           # the last whole input segment
        # Delay line of input spectra, stored twice so that rows w .. w + P - 1 are always
        # X_k, X_(k-1), ..., X_(k-P+1) as one contiguous view (no copy per segment).
        self._spectra = np.zeros((2 * p, seg + 1), dtype=complex)
        self._write = 0
        self._discard = 0
        self._started = False
        self.next_input_sample = int(start_sample)
        self.next_output_sample = int(start_sample)
        self.first_output_sample = int(start_sample)

    @property
    def latency_samples(self) -> int:
        return self.fir.preview_samples

    def _segment(self, x: np.ndarray) -> np.ndarray:
        """One input segment in, the output segment aligned with it out."""
        seg, p = self.segment_samples, self._partitions
        spectrum = scipy.fft.rfft(np.concatenate([self._previous, x]), 2 * seg)
        self._previous = x
        self._write = (self._write - 1) % p
        self._spectra[self._write] = spectrum
        self._spectra[self._write + p] = spectrum
        acc = np.einsum("pk,pk->k", self._spectra[self._write:self._write + p], self._taps_spectra)
        return scipy.fft.irfft(acc, 2 * seg)[seg:]

    def push(self, block) -> np.ndarray:
        """Append input samples; return the newly completed output samples (may be empty).

        The returned array covers sample indices ``first_output_sample`` ..
        ``first_output_sample + len - 1`` (aligned with the input indices).
        """
        x = np.asarray(block, dtype=float).ravel()
        if not np.all(np.isfinite(x)):
            raise ValueError("input block holds non-finite values")
        self.first_output_sample = self.next_output_sample
        if len(x) == 0:
            return np.zeros(0)
        seg, n_taps = self.segment_samples, len(self._taps)
        if not self._started:
            # The filter's input stream starts tail samples before the first input, held at x[0];
            # output n = start is the causal FIR h at stream position n_taps - 1. Segments are
            # aligned so that the P-th is [n_taps - 1, n_taps - 1 + B); the P before it only fill
            # the delay line (their outputs are discarded) and reach below the stream's start,
            # where nothing but the zero padding of the last partition meets them: zeros there.
            lead = self._partitions * seg - (n_taps - 1)
            self._pending = np.concatenate([np.zeros(lead), np.full(self.fir.tail_samples, x[0])])
            self._discard = self._partitions
            self._started = True
        self._pending = np.concatenate([self._pending, x])
        self.next_input_sample += len(x)
        n_segments = len(self._pending) // seg
        outs = []
        for i in range(n_segments):
            y = self._segment(self._pending[i * seg:(i + 1) * seg].copy())
            if self._discard:
                self._discard -= 1
            else:
                outs.append(y)
        self._pending = self._pending[n_segments * seg:].copy()
        if not outs:
            return np.zeros(0)
        out = np.concatenate(outs)
        self.next_output_sample += len(out)
        return out


class _History:
    """The last input samples, appended block by block without copying what is kept.

    ``view()`` is the last ``keep`` samples seen (fewer early in the stream), where ``keep`` is the
    bound given at the latest :meth:`append`, as ``concatenate`` then ``[-keep:]`` would give them;
    but a block costs its own length in copies, not the history's (64 k samples and more).
    """

    def __init__(self):
        self._buf = np.zeros(0)
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    def view(self) -> np.ndarray:
        return self._buf[self._start:self._end]

    def append(self, x: np.ndarray, keep: int) -> None:
        n = len(x)
        if self._end + n > len(self._buf):
            # Move what is kept to the front, into a buffer of twice the bound: the next
            # ~keep samples append without a move.
            kept = self.view()[max(0, len(self) + n - keep):]
            buf = np.empty(max(2 * keep, len(kept) + n, len(self._buf)))
            buf[:len(kept)] = kept
            self._buf, self._start, self._end = buf, 0, len(kept)
        self._buf[self._end:self._end + n] = x
        self._end += n
        self._start = max(self._start, self._end - keep)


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
        self._last_finite = 0.0
        self._install(fir, start_sample)

    def _install(self, fir: InverseFIR, start_sample: int) -> None:
        self.fir = fir
        self._streamer = StreamingInverse(fir, self.segment_samples, start_sample)
        self._pending = _Pending(start_sample)
        self._next_out = int(start_sample)
        self._next_in = int(start_sample)
        self._history = _History()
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
        x, replaced, self._last_finite = hold_last_finite(block, self._last_finite)
        self.nonfinite_replaced += replaced
        return x

    def _history_keep(self) -> int:
        taps = [self.fir] + ([self._old[0].fir] if self._old else [])
        return max(self.history_samples,
                   max(f.tail_samples + f.preview_samples for f in taps) + 4 * self.segment_samples)

    def push(self, block) -> tuple[int, np.ndarray]:
        """Feed contiguous input; return ``(first_sample, u)`` of the outputs now complete."""
        x = self._clean(block)
        self._next_in += len(x)
        self._history.append(x, self._history_keep())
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
            w = fade_weight(k, self.crossfade_samples)
            out = w * u_new + (1.0 - w) * u_old
            if n and k[-1] >= self.crossfade_samples:  # w = 1 from k = L on: the fade is over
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
        primed = self._history.view()[start - hist_first:]
        pending.add(start, streamer.push(primed))
        pending.drop_before(self._next_out)
        self.fir = fir
        self._streamer, self._pending = streamer, pending
        self._old = old
