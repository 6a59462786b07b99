"""The simulated tube and sensor of the ``tube_sim`` node's parameters (``piezo_model.parameters.TUBE_SIM``)."""

from __future__ import annotations

import numpy as np

from piezo_model.drives import DRIVE_QUANTITIES, MODEL_FOR_QUANTITY
from piezo_model.lti import PlantModel, load_model
from piezo_model.sensor import InductiveSensor
from piezo_model.tube import TubeActuator, load_hysteresis_config

__all__ = ["Plant", "plant_from_params", "truth_model"]


class Plant:
    """The simulated tube and its sensor: drive (V or C) in, measured position (um) out.

    One :class:`~piezo_model.tube.TubeActuator` per drive quantity (voltage drive runs the
    Table 1 truth with both hysteresis stages, charge drive the Table 2 truth), one
    :class:`~piezo_model.sensor.InductiveSensor`. Drive samples beyond the plausible range
    (``drive_limits``) are clamped before the tube, so one absurd block cannot drive the
    filter state to overflow; the clamps are counted.
    """

    def __init__(self, tubes: dict, sensor: InductiveSensor, drive_limits: dict):
        self.tubes = dict(tubes)
        self.sensor = sensor
        self.drive_limits = dict(drive_limits)

    def process(self, quantity: str, drive) -> tuple[np.ndarray, int]:
        """One drive block -> (measured position [um], number of drive samples clamped)."""
        _, measured, clamped = self.process_with_truth(quantity, drive)
        return measured, clamped

    def process_with_truth(self, quantity: str, drive) -> tuple[np.ndarray, np.ndarray, int]:
        """One drive block -> (true position [um], measured position [um], drive samples clamped).

        The true position is the tube's output before the sensor (noise, low-pass, ADC): what a
        probe's tip really touches (the DAQ emulator's height channel reads the sample there).
        """
        lim = self.drive_limits[quantity]
        x = np.asarray(drive, dtype=float)
        clamped = int(np.count_nonzero(np.abs(x) > lim))
        if clamped:
            x = np.clip(x, -lim, lim)
        true = self.tubes[quantity].process(x)
        return true, self.sensor.process(true), clamped

    def reset(self) -> None:
        for tube in self.tubes.values():
            tube.reset()
        self.sensor.reset()


def truth_model(params: dict, quantity: str) -> PlantModel:
    """The simulated truth for ``quantity``: the model file, perturbed by the ``truth_*`` parameters."""
    base = load_model(params["truth_model"] or MODEL_FOR_QUANTITY[quantity])
    return base.perturbed(resonance_shift=params["truth_resonance_shift"],
                          damping_scale=params["truth_damping_scale"], gain_error=params["truth_gain_error"])


def plant_from_params(params: dict) -> Plant:
    """Tube (truth, hysteresis) and sensor of the simulator, from the tube_sim parameters."""
    fs = params["sample_rate_hz"]
    hysteresis = load_hysteresis_config(params["hysteresis_file"])
    tubes = {q: TubeActuator(truth_model(params, q), fs, hysteresis_enabled=params["hysteresis_enabled"],
                             hysteresis_config=hysteresis, charge_crossover_hz=params["charge_crossover_hz"])
             for q in DRIVE_QUANTITIES}
    sensor = InductiveSensor(noise_rms_um=params["sensor_noise_rms"], bandwidth_hz=params["sensor_bandwidth_hz"],
                             adc_bits=params["adc_bits"], adc_full_scale_um=params["adc_full_scale_um"],
                             seed=params["seed"], sample_rate_hz=fs)
    return Plant(tubes, sensor, {"voltage": params["drive_limit_v"], "charge": params["drive_limit_c"]})
