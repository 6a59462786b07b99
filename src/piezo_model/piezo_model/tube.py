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

DC-accurate charge drive (Fig. 1(b), ``charge_crossover_hz`` = f_c > 0)::

    q [C] -> q_C = q + LP_c[C_L H_vq[q / C_L] - q] -> H_qx -> T_c(s) -> x [um]

H_vq is the dominant voltage-to-charge hysteresis (the reason charge control
works, Sec. 1.1) and H_qx the small residual charge-to-strain hysteresis that
charge control leaves (Fig. 4(b)). Both have unity large-signal gain, and C_L
(``load_capacitance_f``) only converts volts to the charge H_qx is expressed in
and back, so the DC gains are those of the tables. With
``hysteresis_enabled=False`` both are bypassed and the response is T(s) exactly.

Why charge drive is charge only above a crossover
-------------------------------------------------
Both charge amplifiers impose the current i into the load; the load is the hysteretic piezo
capacitance in parallel with R_L (eqs. 2-4). Kirchhoff's current law at the load,

    dq_C/dt + v_L / R_L = i,                                                   (KCL)

holds for the piezo's charge q_C = C_L H_vq[v_L] and, with q_C = C_L v_L, for the charge q a
linear piezo takes from the same current: what the amplifier's model puts out on ``drive``
(eq. 4). Subtracting the two, with the deviation d = C_L H_vq[v_L] - C_L v_L of the
voltage-to-charge hysteresis,

    q_C = q + d / (1 + s R_L C_L).                                             (split)

Above f_c = 1/(2 pi R_L C_L) the current flows into the capacitance and the charge is imposed
(q_C = q, only H_qx is left); below it the current flows through R_L, the voltage is imposed
and H_vq returns in full, as under voltage drive ("the voltage amplifier, comprised of the two
resistances R_L and R_s", Sec. 2.1.2). With the matched amplifier of eq. 5, R_L C_L = C_s R_s,
so f_c is the crossover 1/(2 pi C_s R_s) of Fig. 1(b): 1.06 Hz with the defaults (10 Mohm,
15 nF). d is evaluated at v_L = q / C_L, first order in the hysteresis (the exact v_L differs
from it by the high-passed d); against the exact implicit solution of (KCL), solved sample by
sample, q_C differs by at most 0.08 % of its range for full-range sines of 0.1-10 Hz. The
low-pass LP_c is discretised by the bilinear transform, DC gain exactly 1, its state carried
across blocks.
``charge_crossover_hz = 0`` (the default) keeps charge drive charge at every frequency. The same
division holds behind the classic amplifier of Fig. 1(a), whose drive the high-pass of eq. 2
already empties below f_c; the graph sets f_c for the DC-accurate amplifier only
(:func:`piezo_model.drives.charge_crossover_hz`), so the classic one behaves as before.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import yaml
from piezo_waveform.filters import BlockFilter

from piezo_model.hysteresis import PrandtlIshlinskii
from piezo_model.lti import PlantModel

__all__ = ["DEFAULT_LOAD_CAPACITANCE_F", "HYSTERESIS_CONFIG", "TubeActuator", "crossover_low_pass_sos",
           "default_hysteresis_config", "load_hysteresis_config"]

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


def crossover_low_pass_sos(crossover_hz: float, sample_rate_hz: float) -> np.ndarray:
    """LP_c(s) = 1 / (1 + s / omega_c), omega_c = 2 pi f_c, by the bilinear transform, as one sos row.

    The share of the voltage-drive hysteresis that DC-accurate charge drive lets through (module
    notes, (split)). Tustin keeps the DC gain at exactly 1: at DC the chain is voltage drive.
    """
    alpha = math.pi * float(crossover_hz) / float(sample_rate_hz)  # omega_c T / 2
    b = alpha / (1.0 + alpha)
    return np.array([[b, b, 0.0, 1.0, -(1.0 - alpha) / (1.0 + alpha), 0.0]])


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
    charge_crossover_hz : float
        f_c [Hz], charge drive only: below it the amplifier imposes the piezo's voltage, not its
        charge, and the voltage-to-charge hysteresis H_vq returns, low-passed at f_c (module
        notes, (split)): 1/(2 pi R_L C_L) for the DC-accurate amplifier of Fig. 1(b). 0 (default)
        applies charge-drive hysteresis at every frequency. Ignored for voltage drive.

    """

    def __init__(self, truth_model: PlantModel, sample_rate_hz: float, hysteresis_enabled: bool = True,
                 hysteresis_config: dict | None = None, load_capacitance_f: float | None = None,
                 charge_crossover_hz: float = 0.0):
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
        f_c = float(charge_crossover_hz)
        if not (math.isfinite(f_c) and 0.0 <= f_c < fs / 2):
            raise ValueError(f"charge_crossover_hz must be finite, >= 0 and below Nyquist, got {charge_crossover_hz}")
        #: f_c [Hz] in force: 0 unless charge drive with hysteresis (the split then applies).
        self.charge_crossover_hz = f_c if (self.drive == "charge" and self.hysteresis_enabled) else 0.0
        # LP_c of (split): the share of H_vq's deviation that reaches the piezo's charge.
        self._crossover_filter = (BlockFilter(crossover_low_pass_sos(self.charge_crossover_hz, fs))
                                  if self.charge_crossover_hz > 0 else None)
        if self.hysteresis_enabled:
            cfg = default_hysteresis_config() if hysteresis_config is None else hysteresis_config
            if not isinstance(cfg, dict):
                raise ValueError("hysteresis_config must be a mapping")
            needs_vq = self.drive == "voltage" or self._crossover_filter is not None
            for key in ("charge_to_position",) + (("voltage_to_charge",) if needs_vq else ()):
                if key not in cfg:
                    raise ValueError(f"hysteresis_config needs a {key!r} section for {self.drive} drive")
            self.h_qx = PrandtlIshlinskii.from_config(cfg["charge_to_position"])
            if needs_vq:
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
        if self._crossover_filter is not None:
            self._crossover_filter.reset()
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
                if self._crossover_filter is not None:
                    # (split): the low-passed deviation of the voltage-to-charge hysteresis at v_L = q / C_L.
                    c_l = self.load_capacitance_f
                    deviation = c_l * self.h_vq.process(u / c_l) - u
                    u = u + self._crossover_filter.process(deviation)
                u = self.h_qx.process(u)
        return self._tube_filter.process(u)
