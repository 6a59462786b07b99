"""The feedforward design of the ``feedforward`` node's parameters (``piezo_model.parameters.FEEDFORWARD``)."""

from __future__ import annotations

from piezo_model.inverse import MODES, InverseFIR
from piezo_model.lti import PlantModel, load_model

__all__ = ["feedforward_design_from_params"]


def feedforward_design_from_params(params: dict) -> tuple[InverseFIR, PlantModel]:
    """The two-sided FIR of the feedforward's FIR modes (eqs. 6, 8, DC gain), and the model G it inverts.

    Raises ValueError with a reason for an unknown mode, a missing model or bad weights.
    """
    mode = params["mode"]
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES} for an FIR design, got {mode!r}")
    model = load_model(params["model_file"])
    weights = {}
    if mode == "optimal_inverse":
        weights = dict(error_weight_q=params["error_weight_q"], input_weight_r=params["input_weight_r"],
                       r_corner_hz=params["r_corner_hz"], r_order=params["r_order"])
    fir = InverseFIR(model, params["sample_rate_hz"], mode=mode,
                     preview_samples=None if params["preview_samples"] < 0 else params["preview_samples"],
                     tail_samples=None if params["tail_samples"] < 0 else params["tail_samples"], **weights)
    return fir, model
