"""How the I/O thread paces the steady state: real time (deadlines on the card's clock) or data-paced.

Mixed into :class:`piezo_daq.engine.StreamEngine`, whose state and block operations (``_take``,
``_write``, ``_read``, ``_hold_started``) they use; :meth:`StreamEngine._stream` picks one by
``realtime``. Pure (no rclpy, no nidaqmx). The rules are described in :mod:`piezo_daq.driver_core`.
"""

from __future__ import annotations

import numpy as np
from piezo_waveform import WARN

__all__ = ["PacedStreaming", "RealTimeStreaming"]


class RealTimeStreaming:
    """``realtime: true``: a block is written when every axis has it, or at its deadline (held, or a slip)."""

    def _stream_realtime(self) -> None:
        b = self.s.block_size
        # A block not there when the FIFO is down to half its depth (at least one block) is held: the write
        # itself and the host's scheduling need the other half.
        margin = b * max(1, self.s.prefill_blocks // 2)
        while not self._stopping():
            self._bound_latency(self.write_pos)
            w = self.write_pos
            deadline = self._clock.time_of(self.ticks_written - margin)
            with self.asm.cond:
                while not self._stopping() and not all(self.asm.ready(w, b)):
                    left = deadline - self.now()
                    if left <= 0:
                        break
                    self.host_clock.wait(self.asm.cond, min(left, 0.05))
            if self._stopping():
                return
            t0 = self.now()
            if self.asm.touched(w, b):
                self._write(self._take(w, b), w)  # every axis, or some (the others hold)
            else:
                self._slip(w)
            t1 = self.now()
            self._read(b)
            self.cycles.append((t0, t1, self.now()))

    def _bound_latency(self, w: int) -> None:
        """After slips, when the late input comes in a backlog: drop the oldest of it to be back on schedule.

        Every slip added a block of latency (:attr:`slip_debt`); once more than ``prefill_blocks`` whole
        blocks wait beyond ``w``, the oldest of them (up to the debt) are dropped, so the stream is on the
        schedule it had before the stall. Input is never dropped otherwise: a source that leads (a
        real-time generator keeps 0.25 s ahead) keeps its lead.
        """
        if self.slip_debt <= 0:
            return
        b, keep = self.s.block_size, self.s.prefill_blocks
        queued = self.asm.ready_blocks(w, b, keep + self.slip_debt // b + 1)
        skip = min((queued - keep) * b, self.slip_debt)
        if skip <= 0:
            return
        self.asm.skip_to(w + skip)
        self.write_pos = w + skip
        self.slip_debt -= skip
        self.stats["skips"] += 1
        for axis, stream in enumerate(self.streams):
            stream.wrote([], w, 0)
            self.report(self._kind(axis, "late_dropped"), f"samples {w}..{w + skip - 1} dropped: they came after "
                        f"the stream had slipped {skip // b} block(s) for them; it is back on its schedule", WARN,
                        skip)

    def _slip(self, index: int) -> None:
        """No axis has the block at ``index`` in time: hold every output one block; the index waits (+1 block)."""
        b = self.s.block_size
        for axis in range(self.s.n_axes):
            self._hold_started(axis, index, b, b, "held at the last value; the stream slips one block (the clock "
                               "runs on wall time: nothing is written in the past)")
            self._holding[axis] = True
            self.streams[axis].wrote([], index, 0)  # what was written before is complete
        self.stats["slips"] += 1
        self.slip_debt += b
        self._write(np.repeat(self.last_written[:, None], b, axis=1), None)


class PacedStreaming:
    """``realtime: false``: every block is written as soon as all axes have it (a missing one holds after a timeout)."""

    def _stream_paced(self) -> None:
        b = self.s.block_size
        waiting_since = None
        while not self._stopping():
            w = self.write_pos
            ready = self.asm.ready(w, b)
            if all(ready):
                waiting_since = None
                self._write(self._take(w, b), w)
                if self.ticks_written - self.ticks_read > self.s.prefill_blocks * b:
                    self._read(b)
                continue
            if any(ready) or self.asm.touched(w, b):
                waiting_since = waiting_since if waiting_since is not None else self.now()
                if self.now() - waiting_since >= self.s.axis_timeout_s:
                    waiting_since = None
                    self._write(self._take(w, b), w)
                    continue
            unread = self.ticks_written - self.ticks_read
            if unread > 0:
                self._read(min(b, unread))
                continue
            with self.asm.cond:
                if not self._stopping() and not any(self.asm.ready(w, b)):
                    self.host_clock.wait(self.asm.cond, 0.05)
