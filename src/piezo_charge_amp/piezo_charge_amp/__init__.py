"""Emulated piezo drive amplifiers (voltage, classic and DC-accurate charge; paper Sec. 2.1)."""

from piezo_charge_amp.amplifiers import (
    DRIVE_MODES,
    TABLE1_AMPLIFIER_POLES_RAD_S,
    TABLE2_LOOP_POLES_RAD_S,
    AmplifierLimits,
    BlockStats,
    ChargeAmplifier,
    DCAccurateChargeAmplifier,
    VoltageAmplifier,
    from_model,
    make_amplifier,
)

__all__ = [
    "DRIVE_MODES",
    "TABLE1_AMPLIFIER_POLES_RAD_S",
    "TABLE2_LOOP_POLES_RAD_S",
    "AmplifierLimits",
    "BlockStats",
    "VoltageAmplifier",
    "ChargeAmplifier",
    "DCAccurateChargeAmplifier",
    "from_model",
    "make_amplifier",
]
