"""The feedforward's two-sided FIR designs: from the ``feedforward`` node's parameters, and for every shipped model.

The node's parameters are ``piezo_model.parameters.FEEDFORWARD``.
"""

from __future__ import annotations

from piezo_model.inverse import MODES, InverseFIR
from piezo_model.lti import PlantModel, load_model, shipped_models

__all__ = ["feedforward_design_from_params", "shipped_model_firs"]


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


def shipped_model_firs(sample_rate_hz: float, input_weight_r: float) -> dict[tuple[str, str], InverseFIR]:
    """The FIR of every shipped model (the paper's Tables 1 and 2) in every mode, with default preview and tail.

    Keyed ``(model name, mode)``, mode one of :data:`piezo_model.inverse.MODES`;
    ``input_weight_r`` is R of the optimal inverse (eq. 8, Q = 1). The reference designs of the
    inverse's and the streaming's tests (each takes about 20 ms).
    """
    firs = {}
    for name in shipped_models():
        model = load_model(name)
        for mode in MODES:
            weights = {"input_weight_r": input_weight_r} if mode == "optimal_inverse" else {}
            firs[name, mode] = InverseFIR(model, sample_rate_hz, mode, **weights)
    return firs
