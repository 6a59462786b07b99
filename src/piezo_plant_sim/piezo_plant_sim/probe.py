"""The simulated z signal of a scanning probe (pure): the sample's height at the tip's true x, y position.

:class:`ProbeSimCore` is what the ``probe_sim`` node runs. It takes two streams, the true position of
the x axis and of the y axis (each a ``tube_sim``'s ``true_position``: the simulation's ground
truth, before the sensor), pairs them sample by sample on the shared clock, and turns each pair
into a height with :class:`piezo_model.sample.TopographyProbe` (sample, first-order z loop, z noise),
built by :mod:`piezo_model.builders.probe` (as the DAQ emulator's height channel builds it).
The output, ``topography`` [um], carries the indices of its inputs, so ``topography[n]`` belongs to
``measured_position[n]`` of both axes.

Pairing (:class:`AxisPairer`), with the rules of every other intake (README, "Bad input"):

- each axis passes its own :class:`~piezo_waveform.intake.BlockIntake` first (rate, quantity and
  unit checked, gaps and restarts reported as ``x_gap``, ``y_restart``, ..., NaN held at the last
  finite value, absurd positions clamped);
- a sample index is computed only when both axes have it, so the two streams may cut their blocks
  anywhere: the output equals the one computed from two whole arrays, bit for bit;
- the samples one axis has and the other never will (the other's stream jumped past them: a lost
  block) are dropped and reported with their range (``x_unpaired`` / ``y_unpaired``); so are the
  oldest samples of an axis that waited longer than ``max_unpaired_samples`` for its partner;
- a restart of one axis starts a new epoch of that axis: its queued samples, and those of the other
  axis that belong to the old epoch, never pair with the new ones (they are dropped and reported).

Nothing else is lost: every sample that has a partner is computed and published once.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from piezo_model.builders.probe import probe_from_params, sample_from_params
from piezo_model.builders.probe import probe_parameter_problems as parameter_problems
from piezo_waveform import WARN, BlockIntake, BlockSequencer

__all__ = ["AXES", "POSITION_LIMIT_UM", "AxisPairer", "ProbeSimCore", "parameter_problems", "sample_from_params"]

AXES = ("x", "y")
#: True positions beyond +-this are clamped (and counted): a tube spans micrometres, so anything near
#: this is a broken stream, and an unbounded value would make a terrace index overflow [um].
POSITION_LIMIT_UM = 1.0e4


class AxisPairer:
    """Pairs two streams of samples on one clock by index (see the module notes).

    Parameters
    ----------
    max_unpaired_samples : int
        Samples one axis may queue while it waits for the other; beyond this the oldest are dropped.
    report : callable, optional
        ``report(kind, detail, level, count)``.

    """

    def __init__(self, max_unpaired_samples: int, report=None):
        self.max_unpaired = int(max_unpaired_samples)
        self.report = report or (lambda kind, detail, level, count: None)
        self.reset()

    def reset(self) -> None:
        """Forget everything queued (lifecycle deactivate); epochs start again."""
        self.queues: dict[str, deque] = {a: deque() for a in AXES}   # [epoch, first, samples] pieces
        self.queued = dict.fromkeys(AXES, 0)
        self.epoch = dict.fromkeys(AXES, 0)
        self.dropped = dict.fromkeys(AXES, 0)

    def push(self, axis: str, first_sample: int, samples: np.ndarray, restart: bool = False) -> list:
        """Queue one accepted block of ``axis``; the pairs now complete, as ``(first, x, y)`` runs in order.

        Consecutive pairs are merged into one run, so a run ends only where a sample index is missing.
        """
        if restart:
            self._drop_all(axis, "its stream restarted (they belong to the old stream)")
            self.epoch[axis] += 1
        data = np.asarray(samples, dtype=float)
        if len(data):
            self.queues[axis].append([self.epoch[axis], int(first_sample), data])
            self.queued[axis] += len(data)
        runs = self._pair()
        for a in AXES:
            if self.queued[a] > self.max_unpaired:
                self._drop_oldest(a, self.queued[a] - self.max_unpaired)
        return runs

    def _pair(self) -> list:
        runs: list = []
        qx, qy = self.queues["x"], self.queues["y"]
        while qx and qy:
            ex, fx, dx = qx[0]
            ey, fy, dy = qy[0]
            if ex != ey:
                # Pieces of an older epoch than the other axis's can never pair (one side restarted).
                old = "x" if ex < ey else "y"
                self._drop_head(old, len(self.queues[old][0][2]), "the other axis restarted")
                continue
            start = max(fx, fy)
            if fx < start:
                self._drop_head("x", start - fx, "y never sent them (its stream has moved past them)")
                continue
            if fy < start:
                self._drop_head("y", start - fy, "x never sent them (its stream has moved past them)")
                continue
            n = min(len(dx), len(dy))
            x, y = dx[:n], dy[:n]
            self._consume("x", n)
            self._consume("y", n)
            if runs and runs[-1][3] == start:
                runs[-1][1].append(x)
                runs[-1][2].append(y)
                runs[-1][3] = start + n
            else:
                runs.append([start, [x], [y], start + n])   # first, x pieces, y pieces, end
        return [(first, np.concatenate(xs), np.concatenate(ys)) for first, xs, ys, _ in runs]

    def _consume(self, axis: str, n: int) -> None:
        q = self.queues[axis]
        epoch, first, data = q[0]
        if n >= len(data):
            q.popleft()
        else:
            q[0] = [epoch, first + n, data[n:]]
        self.queued[axis] -= n

    def _drop_head(self, axis: str, n: int, why: str) -> None:
        first = self.queues[axis][0][1]
        self._consume(axis, n)
        self._reported_drop(axis, first, n, why)

    def _drop_oldest(self, axis: str, n: int) -> None:
        other = "y" if axis == "x" else "x"
        while n > 0 and self.queues[axis]:
            take = min(n, len(self.queues[axis][0][2]))
            self._drop_head(axis, take, f"they waited beyond max_unpaired_samples={self.max_unpaired} for {other}")
            n -= take

    def _drop_all(self, axis: str, why: str) -> None:
        while self.queues[axis]:
            self._drop_head(axis, len(self.queues[axis][0][2]), why)

    def _reported_drop(self, axis: str, first: int, n: int, why: str) -> None:
        if n <= 0:
            return
        self.dropped[axis] += n
        self.report(f"{axis}_unpaired", f"{axis} samples {first}..{first + n - 1} ({n}) dropped unpaired: {why} "
                    f"({self.dropped[axis]} so far)", WARN, n)


class ProbeSimCore:
    """Two true-position streams in, the topography stream out (see the module notes).

    Parameters
    ----------
    params : dict
        The probe_sim node's parameters (``piezo_model.parameters.PROBE_SIM``).
    report : callable, optional
        ``report(kind, detail, level, count)``.

    """

    def __init__(self, params: dict, report=None):
        self.params = dict(params)
        problems = parameter_problems(self.params)
        if problems:
            raise ValueError("; ".join(problems))
        self.report = report or (lambda kind, detail, level, count: None)
        self.sample_rate_hz = float(self.params["sample_rate_hz"])
        self.sample = sample_from_params(self.params)
        self.probe = probe_from_params(self.params, self.sample)
        self.intakes = {a: BlockIntake(BlockSequencer(self.sample_rate_hz, {"position": {"um"}},
                                                      max_block_samples=self.params["max_block_samples"]),
                                       self.report, stream=a, limit=POSITION_LIMIT_UM) for a in AXES}
        self.pairer = AxisPairer(self.params["max_unpaired_samples"], self.report)
        self.samples_out = 0

    def reset(self) -> None:
        """Forget both streams' positions and everything queued (lifecycle activate)."""
        for intake in self.intakes.values():
            intake.reset()
        self.pairer.reset()

    def accept(self, axis: str, first_sample: int, samples, sample_rate: float, quantity: str,
               unit: str) -> list[tuple[int, np.ndarray]]:
        """One true-position block of ``axis`` ('x' or 'y') -> the topography blocks now complete ``(first, um)``."""
        if axis not in AXES:
            raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
        accepted = self.intakes[axis].accept(first_sample, samples, sample_rate, quantity, unit)
        if accepted is None:
            return []
        runs = self.pairer.push(axis, accepted.first_sample, accepted.samples,
                                restart=accepted.verdict.kind == "restart")
        out = []
        for first, x, y in runs:
            out.append((first, self.probe.process(x, y)))
            self.samples_out += len(x)
        return out

    @property
    def pending_samples(self) -> dict:
        """Samples each axis holds while it waits for the other."""
        return dict(self.pairer.queued)

