"""From a node's parameters (``piezo_model.parameters``) to the pure objects that do the work.

The amplifier node, the simulator node, the feedforward node, the offline chain, the DAQ
emulator and the benchmarks all build their objects here, so the same parameters always give
the same amplifier, plant and inverse, and the feedforward's limit check reads the limits
the amplifier enforces (:func:`~piezo_model.builders.amplifier.drive_limits_from_params`).

One module per consumer, imported by its own name (this package imports none of them), so that a
node loads only what it builds: the feedforward needs neither scipy.signal nor numba, which cost
it a second of start-up.

- :mod:`~piezo_model.builders.amplifier`: the amplifier emulation (eqs. 1-5), its limits and the
  ``DriveLimits`` it publishes;
- :mod:`~piezo_model.builders.plant`: the simulated tube (truth, hysteresis) and its sensor;
- :mod:`~piezo_model.builders.probe`: the sample and the z signal of a scanning probe (``probe_sim``, and
  the DAQ emulator's height channel);
- :mod:`~piezo_model.builders.feedforward`: the feedforward's two-sided FIR (eqs. 6 and 8).
"""
