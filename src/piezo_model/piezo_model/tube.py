"""The piezo tube: hysteresis followed by the linear vibrational dynamics (paper Sec. 3).

The measured models G_v(s), G_c(s) of eq. 9 (Tables 1 and 2) run from the
amplifier input to the sensed position. :meth:`PlantModel.split` separates the
amplifier's poles (:mod:`piezo_model.amplifiers`) from the tube part T(s), which
maps the *drive* (voltage across the piezo [V] or charge into it [C]) to position
[um]. This module simulates the tube part only, with the hysteresis in front:

voltage drive (Table 1)::

    v [V] -> H_vq -> q = C_L * v_q [C] -> H_qx -> v_x = q_x / C_L [V] -> T_v(s) -> x [um]

charge drive (Table 2)::

    q [C] -> H_qx -> T_c(s) -> x [um]

H_vq is the dominant voltage-to-charge hysteresis (the reason charge control
works, Sec. 1.1) and H_qx the small residual charge-to-strain hysteresis that
charge control leaves (Fig. 4(b)). Both have unity large-signal gain, and C_L
(``load_capacitance_f``) only converts volts to the charge H_qx is expressed in
and back, so the DC gains are those of the tables. With
``hysteresis_enabled=False`` both are bypassed and the response is T(s) exactly.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from piezo_waveform.filters import BlockFilter

from piezo_model.hysteresis import PrandtlIshlinskii
from piezo_model.lti import PlantModel

__all__ = ["DEFAULT_LOAD_CAPACITANCE_F", "HYSTERESIS_CONFIG", "TubeActuator", "default_hysteresis_config",
           "load_hysteresis_config"]

DEFAULT_LOAD_CAPACITANCE_F = 15e-9  # C_L of eq. 2, the tube's capacitance
#: The shipped calibration (``piezo-experiment calibrate-hysteresis`` writes it).
HYSTERESIS_CONFIG = resources.files("piezo_model.config") / "hysteresis.yaml"


def default_hysteresis_config() -> dict:
    """The calibrated ``piezo_model/config/hysteresis.yaml`` shipped with the package."""
    return yaml.safe_load(HYSTERESIS_CONFIG.read_text())


def load_hysteresis_config(path: str = "") -> dict:
    """A Prandtl-Ishlinskii config file (YAML, sections as in the shipped one); '' gives the shipped one."""
    if not path:
        return default_hysteresis_config()
    file = Path(path).expanduser()
    if not file.is_file():
        raise ValueError(f"hysteresis file {str(file)!r} does not exist")
    try:
        data = yaml.safe_load(file.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"hysteresis file {str(file)!r} cannot be read: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"hysteresis file {str(file)!r}: expected a YAML mapping")
    return data


class TubeActuator:
    """Tube part of the plant: drive (V or C) in, tip position (um) out, state kept across blocks.

    Parameters
    ----------
    truth_model : PlantModel
        The "true" plant, e.g. ``load_model('table1_voltage').perturbed(resonance_shift=0.02)``.
        Its tube part (``truth_model.split()[1]``) is simulated; its ``drive`` selects
        the chain. A model that is already a tube part (no amplifier poles) works too.
    sample_rate_hz : float
        fs of the discretisation. The tube part is discretised with a first-order
        (triangle) hold: the drive is the amplifier's continuous output, known by its
        samples, and moves smoothly between them; only the DAQ's output is held (the
        amplifier emulation discretises with ZOH). Holding twice would add a second
        half-sample delay (17 deg at 5 kHz at 63 kS/s); this way the amplifier and tube
        together match the ZOH model of eq. 9 within 0.6 deg and 0.25 dB up to 5 kHz.
    hysteresis_enabled : bool
        False bypasses H_vq and H_qx: the output is ``sosfilt(T.sos(fs, 'foh'), drive)``.
    hysteresis_config : dict, optional
        Mapping as in ``config/hysteresis.yaml``: sections ``voltage_to_charge`` (H_vq)
        and ``charge_to_position`` (H_qx) for :meth:`PrandtlIshlinskii.from_config`,
        and ``load_capacitance_f``. Default: the shipped calibrated file.
    load_capacitance_f : float, optional
        C_L [F]; overrides the config's value.

    """

    def __init__(self, truth_model: PlantModel, sample_rate_hz: float, hysteresis_enabled: bool = True,
                 hysteresis_config: dict | None = None, load_capacitance_f: float | None = None):
        if not isinstance(truth_model, PlantModel):
            raise ValueError(f"truth_model must be a PlantModel, got {type(truth_model).__name__}")
        fs = float(sample_rate_hz)
        if not np.isfinite(fs) or fs <= 0:
            raise ValueError(f"sample_rate_hz must be finite and positive, got {sample_rate_hz}")
        self.sample_rate_hz = fs
        self.drive = truth_model.drive
        self.tube_model = truth_model.split()[1]
        self.hysteresis_enabled = bool(hysteresis_enabled)
        self._tube_filter = BlockFilter(self.tube_model.sos(fs, hold="foh"))
        self.h_vq = self.h_qx = None
        self.load_capacitance_f = DEFAULT_LOAD_CAPACITANCE_F
        if self.hysteresis_enabled:
            cfg = default_hysteresis_config() if hysteresis_config is None else hysteresis_config
            if not isinstance(cfg, dict):
                raise ValueError("hysteresis_config must be a mapping")
            for key in ("charge_to_position",) + (("voltage_to_charge",) if self.drive == "voltage" else ()):
                if key not in cfg:
                    raise ValueError(f"hysteresis_config needs a {key!r} section for {self.drive} drive")
            self.h_qx = PrandtlIshlinskii.from_config(cfg["charge_to_position"])
            if self.drive == "voltage":
                self.h_vq = PrandtlIshlinskii.from_config(cfg["voltage_to_charge"])
            c_l = cfg.get("load_capacitance_f", DEFAULT_LOAD_CAPACITANCE_F)
            self.load_capacitance_f = float(c_l)
        if load_capacitance_f is not None:
            self.load_capacitance_f = float(load_capacitance_f)
        if not np.isfinite(self.load_capacitance_f) or self.load_capacitance_f <= 0:
            raise ValueError(f"load_capacitance_f must be finite and positive, got {self.load_capacitance_f}")

    @property
    def drive_unit(self) -> str:
        return "V" if self.drive == "voltage" else "C"

    def reset(self) -> None:
        """Back to rest: filter at zero, hysteresis demagnetised."""
        self._tube_filter.reset()
        for h in (self.h_vq, self.h_qx):
            if h is not None:
                h.reset()

    def process(self, drive_block) -> np.ndarray:
        """Drive samples (V across the piezo, or C into it) -> tip position [um]."""
        u = np.asarray(drive_block, dtype=float)
        if u.ndim != 1:
            raise ValueError(f"drive_block must be 1-D, got shape {u.shape}")
        if self.hysteresis_enabled:
            if self.drive == "voltage":
                # H_vq acts on volts; H_qx is parametrised in charge, so convert with C_L and back.
                q = self.load_capacitance_f * self.h_vq.process(u)
                u = self.h_qx.process(q) / self.load_capacitance_f
            else:
                u = self.h_qx.process(u)
        return self._tube_filter.process(u)
