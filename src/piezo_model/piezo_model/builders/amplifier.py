"""The amplifier of the ``amplifier`` node's parameters (``piezo_model.parameters.AMPLIFIER``)."""

from __future__ import annotations

import math

from piezo_model.amplifiers import make_amplifier
from piezo_model.drives import drive_quantity, model_for_drive
from piezo_model.limits import AmplifierLimits, DriveLimits
from piezo_model.lti import load_model

__all__ = ["amplifier_from_params", "amplifier_limits_from_params", "amplifier_model_name", "drive_limits_from_params"]


def amplifier_model_name(params: dict) -> str:
    """The model file whose ``amplifier`` section the amplifier of ``params`` emulates."""
    return params.get("model_file") or model_for_drive(params["drive_mode"])


def amplifier_limits_from_params(params: dict) -> AmplifierLimits:
    """V_lim, I_lim and C_L of the amplifier (``output_voltage_limit_v`` etc.)."""
    return AmplifierLimits(output_voltage_limit_v=params["output_voltage_limit_v"],
                           output_current_limit_a=params["output_current_limit_a"],
                           load_capacitance_f=params["load_capacitance_f"])


def drive_limits_from_params(params: dict, input_range_v: float = math.inf) -> DriveLimits:
    """What the amplifier of ``params`` can put out: drive quantity, gain and limits.

    The amplifier publishes this on its latched ``drive_limits`` topic at configure; a DAQ driver
    publishes the same for the real amplifier with its AO range as ``input_range_v``.
    """
    model = load_model(amplifier_model_name(params))
    quantity = drive_quantity(params["drive_mode"])
    if model.drive != quantity:
        raise ValueError(f"model {model.name!r} was measured with {model.drive} drive; drive_mode "
                         f"{params['drive_mode']!r} needs a {quantity}-drive model")
    return DriveLimits(drive_quantity=quantity, gain=model.amplifier_gain,
                       amplifier=amplifier_limits_from_params(params), input_range_v=input_range_v)


def amplifier_from_params(params: dict):
    """The amplifier emulation of ``drive_mode`` (eqs. 1-5) with its limits, from the amplifier's parameters."""
    mode = params["drive_mode"]
    extra = {}
    if mode != "voltage":
        extra["load_resistance_ohm"] = params["load_resistance_ohm"]
    if mode == "charge_dc_accurate":
        extra["time_constant_mismatch"] = params["time_constant_mismatch"]
    return make_amplifier(mode, load_model(amplifier_model_name(params)), params["sample_rate_hz"],
                          amplifier_limits_from_params(params), input_limit_v=params["input_limit_v"], **extra)
