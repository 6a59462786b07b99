"""The feedforward as a stream (pure): ``desired_position`` blocks in, ``amplifier_input`` blocks out.

:class:`FeedforwardCore` is what the ``feedforward`` node runs:

- the block intake of ``piezo_waveform``: sequence checks (reported), NaN held at the last finite
  value, absurd positions clamped to +-``position_limit_um`` before the filter;
- FIR modes (``dc_gain``, ``exact_inverse`` eq. 6, ``optimal_inverse`` eq. 8): the two-sided FIR of
  ``piezo_model.builders.feedforward.feedforward_design_from_params`` streamed by
  :class:`~piezo_feedforward.stream.FeedforwardStream`, restarted at a gap or a restart of the
  input; re-tuning (mode, Q, R, ...) is designed first (refused with the reason if it fails) and
  installed at the next block boundary, cross-faded;
- ``iterative``: :class:`~piezo_feedforward.learning_stream.LearningStream` on the trajectory's period
  (from the generator's ``trajectory`` topic) within the hardware side's ``drive_limits``;
  ``desired_position`` blocks that come before both are known are held, in order;
- every output sample is checked against the drive limits in stretches (time domain,
  :func:`piezo_model.limits.stream_peaks`); a predicted saturation is reported with the peak.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from pathlib import Path

import numpy as np
from piezo_model.builders.feedforward import feedforward_design_from_params
from piezo_model.limits import DriveLimits, stream_peaks
from piezo_model.lti import load_model
from piezo_waveform import WARN, BlockIntake, BlockSequencer

from piezo_feedforward.learning import InputLimits, LearningConfig
from piezo_feedforward.learning_stream import LearningStream
from piezo_feedforward.stream import FeedforwardStream
from piezo_feedforward.wave_table import load_wave_table

__all__ = ["FIR_PARAMS", "ILC_RUNTIME", "FeedforwardCore"]

FIR_PARAMS = ("mode", "model_file", "error_weight_q", "input_weight_r", "r_corner_hz", "r_order", "preview_samples",
              "tail_samples")
#: What may change while the iterative mode streams.
ILC_RUNTIME = ("ilc_learning_enabled", "wave_table_file", "limit_check_samples", "position_limit_um", "range_um")
MAX_HELD_BLOCKS = 4096


class FeedforwardCore:
    """The feedforward of one axis (see the module notes).

    Parameters
    ----------
    params : dict
        The feedforward node's parameters (``piezo_model.parameters.FEEDFORWARD``).
    report : callable, optional
        ``report(kind, detail, level, count)``.

    """

    def __init__(self, params: dict, report=None):
        self.params = dict(params)
        self.report = report or (lambda kind, detail, level, count: None)
        self.fs = float(self.params["sample_rate_hz"])
        accepted = {"position": {"um"}}
        self.intake = BlockIntake(BlockSequencer(self.fs, accepted, max_block_samples=self.params["max_block_samples"]),
                                  self.report, limit=self.params["position_limit_um"])
        self.measured_intake = BlockIntake(BlockSequencer(self.fs, accepted,
                                                          max_block_samples=self.params["max_block_samples"]),
                                           self.report, stream="measured", hold_nonfinite=False)
        self.iterative = self.params["mode"] == "iterative"
        if self.iterative:
            self.model, self.fir = load_model(self.params["model_file"]), None
        else:
            self.fir, self.model = feedforward_design_from_params(self.params)
        self.stream: FeedforwardStream | None = None
        self.learning: LearningStream | None = None
        self.drive_limits: DriveLimits | None = None
        self.period_samples: int | None = None
        self._held: deque = deque()
        self._pending_design = None
        self._stretch: list[np.ndarray] = []
        self._stretch_n = 0
        self._last_u = np.zeros(0)
        self.predicted_peak_input_v = None

    # ------------------------------------------------------------------ inputs from other nodes
    def set_drive_limits(self, limits: DriveLimits) -> list[dict]:
        """The hardware side's limits (``drive_limits`` topic): for the check, and for learning."""
        self.drive_limits = limits
        return self._maybe_start_learning()

    def set_trajectory(self, period_samples: int, first_sample: int = 0) -> list[dict]:
        """The generator's trajectory (``trajectory`` topic); a new period restarts the learning.

        The period is the trajectory's whole-sample repeat (several cycles of its frequency where
        fs / f is not an integer): the learner's table, its FFT grid and its "periods" are that repeat.
        """
        period = int(period_samples)
        if period == self.period_samples:
            return []
        self.period_samples = period
        events = []
        if self.iterative and self.learning is not None:
            events.append({"kind": "trajectory_changed", "first_sample": int(first_sample),
                           "detail": f"the trajectory's period is now {period} samples: learning restarts"})
            self.learning = None
        return events + self._maybe_start_learning()

    @property
    def waiting_for(self) -> list[str]:
        """What the iterative mode still needs before it puts anything out."""
        if not self.iterative or self.learning is not None:
            return []
        missing = []
        if self.period_samples is None:
            missing.append("the trajectory (topic `trajectory`)")
        elif self.period_samples < 4:
            missing.append("a periodic trajectory (its period on the sample grid is unknown)")
        if self.drive_limits is None:
            missing.append("the drive limits (topic `drive_limits`)")
        return missing

    def _maybe_start_learning(self) -> list[dict]:
        if not self.iterative or self.learning is not None or self.waiting_for:
            return []
        p = self.params
        period = self.period_samples
        cfg = LearningConfig(learning_gain=p["ilc_learning_gain"], max_frequency_hz=p["ilc_max_frequency_hz"],
                             resonance_uncertainty=p["ilc_resonance_uncertainty"],
                             damping_uncertainty=p["ilc_damping_uncertainty"],
                             gain_uncertainty=p["ilc_gain_uncertainty"], max_uncertainty=p["ilc_max_uncertainty"],
                             measured_response=bool(p["ilc_measured_response"]),
                             input_weight_r=p["ilc_input_weight_r"], r_corner_hz=p["ilc_r_corner_hz"],
                             r_order=p["r_order"], min_improvement=p["ilc_min_improvement"],
                             patience=p["ilc_patience"], max_iterations=p["ilc_max_iterations"],
                             range_um=p["range_um"])
        initial = None
        table_file = p["wave_table_file"]
        if table_file and Path(table_file).expanduser().is_file():
            try:
                initial = load_wave_table(table_file, period)
            except ValueError as exc:
                self.report("wave_table_refused", f"{exc}; starting from the optimal inverse", WARN, 1)
        ppi = int(p["ilc_periods_per_iteration"]) or max(2, int(np.ceil(0.03 * self.fs / period)))
        inverse = dict(mode="optimal_inverse", error_weight_q=p["error_weight_q"], input_weight_r=p["input_weight_r"],
                       r_corner_hz=p["r_corner_hz"], r_order=p["r_order"])
        self.learning = LearningStream(self.model, self.fs, period, cfg, InputLimits(self.drive_limits,
                                                                                     p["ilc_limit_margin"]),
                                       inverse, settle_samples=int(round(p["ilc_settle_s"] * self.fs)),
                                       periods_per_iteration=ppi, crossfade_samples=min(int(p["crossfade_samples"]),
                                                                                        period),
                                       initial_u=initial, learning_enabled=bool(p["ilc_learning_enabled"]))
        return []

    # ------------------------------------------------------------------ re-tuning
    def validate_change(self, changes: dict) -> str | None:
        """Why ``changes`` cannot be applied now (None: they can; a new design is kept for :meth:`apply_change`)."""
        self._pending_design = None
        if "mode" in changes and (changes["mode"] == "iterative") != self.iterative:
            return ("switching between 'iterative' and the FIR modes at run time is not supported; restart the "
                    "node with the new mode")
        if self.iterative:
            other = sorted(set(changes) - set(ILC_RUNTIME))
            if other:
                return f"{other} cannot change while the iterative mode streams (restart the node)"
            return None
        if set(changes) & set(FIR_PARAMS):
            trial = dict(self.params)
            trial.update(changes)
            try:
                self._pending_design = feedforward_design_from_params(trial)
            except (ValueError, OSError) as exc:
                return str(exc)
        return None

    def apply_change(self, changes: dict) -> bool:
        """Apply validated changes; True if a new filter was installed (at the next block boundary)."""
        self.params.update(changes)
        if "position_limit_um" in changes:
            self.intake.limit = float(changes["position_limit_um"])
        if self.iterative:
            if "ilc_learning_enabled" in changes and self.learning is not None:
                self.learning.set_learning_enabled(bool(changes["ilc_learning_enabled"]))
            if "range_um" in changes and self.learning is not None and self.learning.learner is not None:
                learner = self.learning.learner
                learner.config = dataclasses.replace(learner.config, range_um=float(changes["range_um"]))
            return False
        if self._pending_design is None:
            return False
        self.fir, self.model = self._pending_design
        self._pending_design = None
        if self.stream is not None:
            self.stream.switch(self.fir)  # next block boundary, cross-faded
        return True

    # ------------------------------------------------------------------ streams
    def push_desired(self, first_sample: int, samples, sample_rate: float, quantity: str = "position",
                     unit: str = "um") -> tuple[list[tuple[int, np.ndarray]], list[dict]]:
        """One desired_position block -> (amplifier_input blocks, learning events)."""
        accepted = self.intake.accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is None:
            return [], []
        if self.iterative:
            return self._push_iterative(accepted.first_sample, accepted.samples)
        if self.stream is None or accepted.verdict.kind in ("gap", "restart", "first"):
            # A new segment: outputs still waiting for preview beyond the gap are dropped.
            self.stream = FeedforwardStream(self.fir, self.params["block_size"], accepted.first_sample,
                                            self.params["crossfade_samples"])
        out_first, u = self.stream.push(accepted.samples)
        outs = [(out_first, u)] if len(u) else []
        for _, block in outs:
            self._check_limits(block)
        return outs, []

    def release_held(self) -> tuple[list[tuple[int, np.ndarray]], list[dict]]:
        """The blocks held while the iterative mode waited, once it can start (else nothing).

        Call after :meth:`set_drive_limits` / :meth:`set_trajectory`: a batch generator may have sent
        its whole window before the limits arrived and waits for measured blocks, so the held blocks
        must go out now, not with the next desired block.
        """
        if not self.iterative or self.learning is None or not self._held:
            return [], []
        outs, events = self._drain_held()
        for _, block in outs:
            self._check_limits(block)
        return outs, events

    def _drain_held(self) -> tuple[list[tuple[int, np.ndarray]], list[dict]]:
        """Answer the held desired blocks, oldest first, now that the learning stream exists."""
        outs, events = [], []
        while self._held:
            o, e = self.learning.push_desired(*self._held.popleft())
            outs += o
            events += e
        return outs, events

    def _push_iterative(self, first: int, y_d: np.ndarray):
        if self.learning is None:
            self._held.append((first, y_d))
            if len(self._held) > MAX_HELD_BLOCKS:
                old, _ = self._held.popleft()
                self.report("held_dropped", f"block {old} dropped: waiting too long for " + ", ".join(self.waiting_for),
                            WARN, 1)
            return [], []
        outs, events = self._drain_held()
        o, e = self.learning.push_desired(first, y_d)
        outs += o
        events += e
        for _, block in outs:
            self._check_limits(block)
        return outs, events

    def push_measured(self, first_sample: int, samples, sample_rate: float, quantity: str = "position",
                      unit: str = "um") -> list[dict]:
        """One measured_position block (iterative mode): learning events."""
        if not self.iterative or self.learning is None:
            return []
        accepted = self.measured_intake.accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is None:
            return []
        return self.learning.push_measured(accepted.first_sample, accepted.samples)

    @property
    def latency_samples(self) -> int:
        return 0 if self.iterative else self.fir.preview_samples

    def _check_limits(self, u: np.ndarray) -> None:
        # Every output sample is checked once, in stretches, with the sample before each stretch
        # (a step across the boundary counts too).
        self._stretch.append(u)
        self._stretch_n += len(u)
        if self._stretch_n < self.params["limit_check_samples"]:
            return
        stretch = np.concatenate([self._last_u, *self._stretch])
        self._last_u, self._stretch, self._stretch_n = stretch[-1:], [], 0
        if self.drive_limits is None or len(stretch) < 2:
            self.predicted_peak_input_v = float(np.max(np.abs(stretch))) if len(stretch) else None
            return
        pred = stream_peaks(stretch, self.fs, self.drive_limits)
        self.predicted_peak_input_v = pred["peak_input_v"]
        if pred["warning"]:
            self.report("saturation_predicted", pred["warning"], WARN, 1)
