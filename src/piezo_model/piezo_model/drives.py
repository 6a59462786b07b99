"""The one map from a drive to its model, quantity and unit.

The amplifier's ``drive_mode`` selects how the piezo is driven (paper Sec. 2.1): by voltage
(Table 1 was measured so), by the classic charge amplifier of Fig. 1(a), or by the DC-accurate
grounded-load charge amplifier of Fig. 1(b) (Table 2 was measured with it). The drive mode fixes
the quantity the amplifier puts out on ``drive`` (voltage across the piezo in V, or charge into
it in C) and the shipped model the feedforward inverts; the simulated tube picks its truth by
the quantity it receives, and its hysteresis by the amplifier (:func:`charge_crossover_hz`).
"""

from __future__ import annotations

import math

__all__ = [
    "DRIVE_MODES", "DRIVE_QUANTITIES", "MODEL_FOR_QUANTITY", "UNIT_FOR_QUANTITY", "charge_crossover_hz",
    "drive_quantity", "model_for_drive",
]

DRIVE_MODES = ("voltage", "charge", "charge_dc_accurate")
#: quantity put out on ``drive`` per drive mode.
_QUANTITY = {"voltage": "voltage", "charge": "charge", "charge_dc_accurate": "charge"}
DRIVE_QUANTITIES = ("voltage", "charge")
#: Unit of each Waveform quantity (``piezo_msgs/Waveform.quantity`` -> ``unit``).
UNIT_FOR_QUANTITY = {"position": "um", "voltage": "V", "charge": "C"}
#: Table 1 was measured with voltage drive, Table 2 with the DC-accurate charge amplifier.
MODEL_FOR_QUANTITY = {"voltage": "table1_voltage", "charge": "table2_charge"}


def _check(drive_mode: str) -> str:
    if drive_mode not in _QUANTITY:
        raise ValueError(f"drive_mode must be one of {DRIVE_MODES}, got {drive_mode!r}")
    return drive_mode


def drive_quantity(drive_mode: str) -> str:
    """``voltage`` or ``charge``: what the amplifier in ``drive_mode`` puts out on ``drive``."""
    return _QUANTITY[_check(drive_mode)]


def model_for_drive(drive_mode: str) -> str:
    """Name of the shipped model (Table 1 or 2) measured with the amplifier of ``drive_mode``."""
    return MODEL_FOR_QUANTITY[drive_quantity(drive_mode)]


def charge_crossover_hz(amplifier_params: dict) -> float:
    """The simulated tube's ``charge_crossover_hz`` behind the amplifier of ``amplifier_params`` [Hz].

    1/(2 pi R_L C_L) for the DC-accurate amplifier of Fig. 1(b): below it the amplifier imposes the
    piezo's voltage and the voltage-drive hysteresis returns (``piezo_model.tube``, (split)); with
    matched time constants (eq. 5) this is its crossover 1/(2 pi C_s R_s). 0 for voltage drive and
    the classic amplifier (charge at every frequency, as before). ``amplifier_params`` holds the
    amplifier node's ``drive_mode``, ``load_resistance_ohm`` [ohm] and ``load_capacitance_f`` [F].
    """
    if _check(amplifier_params["drive_mode"]) != "charge_dc_accurate":
        return 0.0
    return 1.0 / (2.0 * math.pi * float(amplifier_params["load_resistance_ohm"])
                  * float(amplifier_params["load_capacitance_f"]))
