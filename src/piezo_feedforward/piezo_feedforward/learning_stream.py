"""The iterative feedforward on a block stream: the wave table by sample index, learned from measured periods.

Pure numpy. The learning law itself is :class:`~piezo_feedforward.learning.IterativeLearner`; this
module places its table on the stream (phase = sample index mod P), collects the measured periods
it learns from and cross-fades each new table in at a period boundary.
"""

from __future__ import annotations

import numpy as np
from piezo_waveform.fades import fade_weight

from piezo_feedforward.learning import InputLimits, IterativeLearner, LearningConfig

__all__ = ["LearningStream"]


class _Version:
    __slots__ = ("start", "table", "previous", "fade")

    def __init__(self, start: int, table: np.ndarray, previous: np.ndarray | None, fade: int):
        self.start, self.table, self.previous, self.fade = int(start), table, previous, int(fade)


class LearningStream:
    """The ``iterative`` feedforward on a live stream: desired blocks in, wave-table blocks out.

    - ``push_desired(first, y_d)``: the first complete period of y_d (P contiguous samples, placed
      by index mod P) becomes the reference; until then blocks are held and then answered in
      order. Afterwards every sample n is answered at once with the wave table at n mod P (the
      output is aligned with the trajectory's phase by the sample index; no preview latency).
      A y_d sample differing from the reference (the trajectory changed) restarts the collection
      and the learning (event ``trajectory_changed``).
    - ``push_measured(first, y)``: complete periods [k P, (k + 1) P) of measured_position that
      start at least ``settle_samples`` after the current table took full effect are collected;
      a period with a gap (missing samples, non-finite values) is skipped (event ``period_gap``).
      After ``periods_per_iteration`` periods the learner updates the table; the new table starts
      at the first period boundary not yet sent (the graph's latency only delays it) and is
      cross-faded in over ``crossfade_samples``.

    Events (dicts with ``kind``) are returned for the node's ``/diagnostics``.
    """

    def __init__(self, model, sample_rate_hz: float, period_samples: int, config: LearningConfig | None = None,
                 limits: InputLimits | None = None, inverse_params: dict | None = None, settle_samples: int = 0,
                 periods_per_iteration: int = 2, crossfade_samples: int = 0, initial_u=None,
                 learning_enabled: bool = True, tolerance_um: float = 1e-6):
        if int(period_samples) != period_samples or period_samples < 4:
            raise ValueError(f"period_samples must be an integer >= 4, got {period_samples!r}")
        if periods_per_iteration < 1 or settle_samples < 0 or crossfade_samples < 0:
            raise ValueError("need periods_per_iteration >= 1, settle_samples >= 0, crossfade_samples >= 0")
        self.model, self.fs, self.period_samples = model, float(sample_rate_hz), int(period_samples)
        self.config = config or LearningConfig()
        self.limits, self.inverse_params = limits, inverse_params
        self.settle = int(settle_samples)
        self.m = int(periods_per_iteration)
        self.fade = min(int(crossfade_samples), self.period_samples)
        self.initial_u = None if initial_u is None else np.asarray(initial_u, float)
        if self.initial_u is not None and len(self.initial_u) != self.period_samples:
            raise ValueError(f"initial wave table holds {len(self.initial_u)} samples, "
                             f"the period is {self.period_samples}")
        self.learning_enabled = bool(learning_enabled)
        self.tol = float(tolerance_um)
        self.learner: IterativeLearner | None = None
        self._reset_collection()
        self.next_out = None
        self.periods_skipped = 0
        self.blocks_held = 0

    # ------------------------------------------------------------------ state
    def _reset_collection(self) -> None:
        self.learner = None
        self.y_d = None
        self._collect_first = None
        self._collect = np.zeros(0)
        self._held: list[tuple[int, np.ndarray]] = []
        self.version: _Version | None = None
        self._measure_from = None
        self._periods: list[np.ndarray] = []
        self._mbuf_start = None
        self._mbuf = np.zeros(0)
        self._m_last_end = None

    @property
    def ready(self) -> bool:
        return self.learner is not None

    def set_learning_enabled(self, enabled: bool) -> None:
        """Learn (True) or only replay the current table (False); takes effect at the next period."""
        self.learning_enabled = bool(enabled)
        if self.learner is not None:
            self.learner.set_enabled(self.learning_enabled)

    @property
    def state(self) -> str:
        """collecting, learning, replay or stopped (``piezo_msgs/LearningState.state``)."""
        if self.learner is None:
            return "collecting"
        if self.learner.stopped:
            return "replay" if self.learner.stop_reason == "learning_disabled" else "stopped"
        return "learning"

    @property
    def table(self) -> np.ndarray | None:
        return None if self.learner is None else self.learner.u

    def _start_learning(self) -> list[dict]:
        self.learner = IterativeLearner(self.model, self.fs, self.y_d, self.config, self.limits, self.initial_u,
                                        self.inverse_params)
        if not self.learning_enabled:
            self.learner.set_enabled(False)
        self.version = _Version(-(1 << 62), self.learner.u.copy(), None, 0)
        self._measure_from = None   # set by the first output
        ev = {"kind": "learning_started", **self.learner.summary(),
              "initial_within_limits": self.learner.initial_within_limits}
        return [ev]

    def _table_samples(self, first: int, n: int) -> np.ndarray:
        v = self.version
        idx = np.arange(first, first + n, dtype=np.int64)
        ph = np.mod(idx, self.period_samples)
        out = v.table[ph]
        if v.previous is not None and v.fade > 0:
            w = fade_weight(idx - v.start, v.fade)
            out = w * out + (1 - w) * v.previous[ph]
        return out

    # ---------------------------------------------------------------- desired
    def push_desired(self, first: int, y_d) -> tuple[list[tuple[int, np.ndarray]], list[dict]]:
        """Returns ``(outputs, events)``; outputs are ``(first_sample, u)`` blocks in order."""
        x = np.asarray(y_d, dtype=float).ravel()
        first = int(first)
        events: list[dict] = []
        if self.learner is not None and len(x):
            ref = self.y_d[np.mod(np.arange(first, first + len(x), dtype=np.int64), self.period_samples)]
            bad = ~np.isfinite(x) | (np.abs(np.where(np.isfinite(x), x, 0.0) - ref) > self.tol)
            if np.any(np.isfinite(x) & bad):
                events.append({"kind": "trajectory_changed", "first_sample": first,
                               "detail": "desired_position differs from the learned period: learning restarts"})
                self._reset_collection()
        if self.learner is None:
            if self._collect_first is None or first != self._collect_first + len(self._collect) \
                    or not np.all(np.isfinite(x)):
                self._collect_first, self._collect = first, np.zeros(0)
                if self._held:
                    events.append({"kind": "collection_restarted", "first_sample": first})
                self._held = []
            if np.all(np.isfinite(x)):
                self._collect = np.concatenate([self._collect, x])
            self._held.append((first, x))
            self.blocks_held += 1
            if len(self._collect) < self.period_samples:
                return [], events
            seg = self._collect[: self.period_samples]
            table = np.empty(self.period_samples)
            phase = np.arange(self._collect_first, self._collect_first + self.period_samples)
            table[np.mod(phase, self.period_samples)] = seg
            self.y_d = table
            events += self._start_learning()
            held, self._held = self._held, []
            outs = [(f0, self._table_samples(f0, len(b))) for f0, b in held]
        else:
            outs = [(first, self._table_samples(first, len(x)))] if len(x) else []
        if outs:
            end = outs[-1][0] + len(outs[-1][1])
            if self._measure_from is None:
                self._measure_from = self._boundary(outs[0][0]) + self.settle
            self.next_out = end if self.next_out is None else max(self.next_out, end)
        return outs, events

    def _boundary(self, n: int) -> int:
        return -(-int(n) // self.period_samples) * self.period_samples

    # ---------------------------------------------------------------- measured
    def push_measured(self, first: int, y) -> list[dict]:
        """Feed measured_position; returns events (``iteration`` records, ``period_gap``, ...)."""
        if self.learner is None or self.learner.stopped or self._measure_from is None:
            return []
        y = np.asarray(y, dtype=float).ravel()
        first = int(first)
        events: list[dict] = []
        last, self._m_last_end = self._m_last_end, max(self._m_last_end or first + len(y), first + len(y))
        if last is not None and first > last and first > self._measure_from:
            # Samples [last, first) never came: every period touching them is unusable.
            self.periods_skipped += 1
            events.append({"kind": "period_gap", "first_sample": int(last), "missing": int(first - last),
                           "detail": f"measured_position samples {last}..{first - 1} missing: the periods "
                                     "overlapping them are not used for learning"})
            self._mbuf_start, self._mbuf = None, np.zeros(0)
        elif self._mbuf_start is not None and first != self._mbuf_start + len(self._mbuf):
            self._mbuf_start, self._mbuf = None, np.zeros(0)
        if self._mbuf_start is None:
            start = max(self._boundary(first), self._measure_from)
            start = self._boundary(start)
            if first + len(y) <= start:
                return events
            y = y[start - first:]
            first = start
            self._mbuf_start, self._mbuf = first, np.zeros(0)
        self._mbuf = np.concatenate([self._mbuf, y])
        while len(self._mbuf) >= self.period_samples:
            period, self._mbuf = self._mbuf[: self.period_samples], self._mbuf[self.period_samples:]
            start = self._mbuf_start
            self._mbuf_start += self.period_samples
            if not np.all(np.isfinite(period)):
                self.periods_skipped += 1
                events.append({"kind": "period_gap", "first_sample": int(start),
                               "detail": f"non-finite measured samples in the period starting at {start}"})
                continue
            self._periods.append(period)
            if len(self._periods) >= self.m:
                events += self._iterate()
                break
        return events

    def _iterate(self) -> list[dict]:
        rec = self.learner.update(np.vstack(self._periods))
        self._periods = []
        events = [{"kind": "iteration", **rec}]
        new = self.learner.u
        if not np.array_equal(new, self.version.table):
            start = self._boundary(self.next_out if self.next_out is not None else 0)
            self.version = _Version(start, new.copy(), self.version.table, self.fade)
            self._measure_from = start + self.fade + self.settle
            events[0]["table_start_sample"] = start
        self._mbuf_start, self._mbuf = None, np.zeros(0)
        if self.learner.stopped:
            events.append({"kind": "learning_stopped", "reason": self.learner.stop_reason,
                           "best_iteration": rec.get("best_iteration"), "iterations": self.learner.iteration})
        return events
