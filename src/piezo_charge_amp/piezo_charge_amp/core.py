"""The amplifier as a stream (pure): checked input blocks in, limited drive blocks out, a ramp to zero.

:class:`AmplifierCore` is what the ``amplifier`` node runs and what a DAQ emulator puts behind an
analog output: the block intake of ``piezo_waveform`` (sequence checks, reported), the amplifier
model of ``piezo_model`` built from the node's parameters (eqs. 1-5 with its voltage, current and
slew limits, NaN held and absurd inputs clamped before its dynamics), and the raised-cosine ramp to
zero that every stop ends with.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from piezo_model.builders.amplifier import amplifier_from_params, amplifier_model_name, drive_limits_from_params
from piezo_waveform import WARN, BlockIntake, BlockSequencer

__all__ = ["AmplifierCore"]

_STAT_KEYS = ("voltage_clipped", "current_clipped", "nonfinite_replaced", "input_clipped")


class AmplifierCore:
    """One amplifier channel.

    Parameters
    ----------
    params : dict
        The amplifier node's parameters (``piezo_model.parameters.AMPLIFIER``).
    report : callable, optional
        ``report(kind, detail, level, count)`` for every event (the node's diagnostics).

    """

    def __init__(self, params: dict, report=None):
        self.params = dict(params)
        self.report = report or (lambda kind, detail, level, count: None)
        self.model_name = amplifier_model_name(self.params)
        self.amplifier = amplifier_from_params(self.params)
        self.drive_limits = drive_limits_from_params(self.params)
        self.sample_rate_hz = float(self.params["sample_rate_hz"])
        # The amplifier model holds NaN and clamps its input itself (and counts both), so the
        # intake only checks the sequence.
        self.intake = BlockIntake(BlockSequencer(self.sample_rate_hz, {"voltage": {"V"}},
                                                 max_block_samples=self.params["max_block_samples"]),
                                  self.report, hold_nonfinite=False)
        self.totals: Counter = Counter()

    @property
    def output_quantity(self) -> str:
        return self.amplifier.output_quantity

    @property
    def output_unit(self) -> str:
        return self.amplifier.output_unit

    @property
    def last_output(self) -> float:
        return self.amplifier.last_output

    def process(self, first_sample: int, samples, sample_rate: float, quantity: str = "voltage",
                unit: str = "V") -> tuple[int, np.ndarray] | None:
        """One amplifier_input block -> ``(first_sample, drive)``, or None if the block is refused."""
        accepted = self.intake.accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is None:
            return None
        out, stats = self.amplifier.process(accepted.samples)
        for key in _STAT_KEYS:
            value = getattr(stats, key)
            if value:
                self.totals[key] += value
                self.report(key, f"{value} samples in block {accepted.first_sample} ({self.totals[key]} so far)",
                            WARN, value)
        return accepted.first_sample, out

    def ramp_to_zero(self, max_blocks: int = 10) -> list[tuple[int, np.ndarray]]:
        """Blocks that take the output to 0, indexed after the last input block: the stop ramp.

        A raised cosine from the last output sent over ``stop_ramp_s`` (lengthened where the slew
        limit needs more; :mod:`piezo_model.stop_ramp`), in blocks of at most one second, at most
        ``max_blocks`` of them (a longer ramp is reported incomplete). Empty if nothing was ever
        put out or the output is already at rest. The stream position moves past the ramp and is
        then forgotten, so the next input block starts a new stream.
        """
        first = self.intake.expected
        blocks: list[tuple[int, np.ndarray]] = []
        if first is not None:
            wanted = max(1, round(float(self.params["stop_ramp_s"]) * self.sample_rate_hz))
            for _ in range(int(max_blocks)):
                ramp = self.amplifier.ramp_to_zero(wanted, n_max=int(self.sample_rate_hz))
                if len(ramp) == 0:
                    break
                blocks.append((first, ramp))
                first += len(ramp)
            if self.amplifier.last_output != 0.0:
                self.report("ramp_incomplete", f"output still at {self.amplifier.last_output:.4g} "
                            f"{self.output_unit} after {max_blocks} s of ramp within the slew limit", WARN, 1)
        self.intake.reset()
        return blocks
