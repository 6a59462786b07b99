"""The piezo tube: hysteresis followed by the linear vibrational dynamics (paper Sec. 3).

The measured models G_v(s), G_c(s) of eq. 9 (Tables 1 and 2) run from the
amplifier input to the sensed position. :meth:`PlantModel.split` separates the
amplifier's poles (emulated by ``piezo_charge_amp``) from the tube part T(s), which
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

import dataclasses
from pathlib import Path

import numpy as np
import yaml
from piezo_feedforward.lti_model import PlantModel
from piezo_waveform.filters import BlockFilter

from .hysteresis import PrandtlIshlinskii

__all__ = ["DEFAULT_LOAD_CAPACITANCE_F", "Fig4Result", "TubeActuator", "default_hysteresis_config",
           "filtered_triangle", "loop_width_pct", "run_dc_gain_experiment"]

DEFAULT_LOAD_CAPACITANCE_F = 15e-9  # C_L of eq. 2, the tube's capacitance


def default_hysteresis_config() -> dict:
    """The calibrated ``config/hysteresis.yaml`` (source tree, else the installed share directory)."""
    candidates = [Path(__file__).resolve().parents[1] / "config" / "hysteresis.yaml"]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("piezo_plant_sim")) / "config" / "hysteresis.yaml")
    except Exception:  # noqa: BLE001 - no ROS, or package not installed: the source tree is all there is
        pass
    for path in candidates:
        if path.is_file():
            return yaml.safe_load(path.read_text())
    raise FileNotFoundError(f"hysteresis.yaml not found in {[str(p) for p in candidates]}")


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


# ----------------------------------------------------------------------------- Fig. 4 experiment
def filtered_triangle(t_s, frequency_hz: float, amplitude_um: float) -> np.ndarray:
    """Desired trajectory y_d of Sec. 3.1: a triangle's first three odd harmonics.

    y_d(t) = A * sum_{k=0..2} (-1)^k sin((2k+1) w t) / (2k+1)^2 / sum_k 1/(2k+1)^2,
    i.e. the 8/pi^2 Fourier series rescaled so that the peak (at w t = pi/2) is exactly A.
    Rising zero crossings at t = n/f, falling ones at t = (n + 1/2)/f.
    """
    k = np.arange(3)
    h = 2 * k + 1
    wt = 2 * np.pi * frequency_hz * np.asarray(t_s, dtype=float)
    series = np.sum(((-1.0) ** k / h**2)[:, None] * np.sin(h[:, None] * wt[None, :]), axis=0)
    return amplitude_um * series / np.sum(1.0 / h**2)


def loop_width_pct(t_s, y_um, frequency_hz: float, amplitude_um: float, start_s: float, periods: int) -> float:
    """Hysteresis width at zero desired position (Fig. 4), in % of the 2A range.

    The output is interpolated at each falling and each rising zero crossing of y_d
    in ``[start_s, start_s + periods/f)``; width = mean(falling) - mean(rising).
    """
    n0 = round(start_s * frequency_hz)
    n = np.arange(n0, n0 + periods)
    rising = np.interp(n / frequency_hz, t_s, y_um)
    falling = np.interp((n + 0.5) / frequency_hz, t_s, y_um)
    return float(100.0 * (falling.mean() - rising.mean()) / (2 * amplitude_um))


@dataclasses.dataclass
class Fig4Result:
    """Outcome of :func:`run_dc_gain_experiment` (all arrays over the measured periods)."""

    t_s: np.ndarray
    desired_um: np.ndarray
    position_um: np.ndarray
    drive: np.ndarray
    width_pct: float
    rms_error_pct: float


def run_dc_gain_experiment(model: PlantModel, hysteresis_config: dict | None = None, hysteresis_enabled: bool = True,
                           frequency_hz: float = 10.0, amplitude_um: float = 2.0, sample_rate_hz: float = 63000.0,
                           settle_periods: int = 2, measure_periods: int = 3, block: int = 0,
                           truth_model: PlantModel | None = None) -> Fig4Result:
    """DC-gain open-loop run of Sec. 3 (Fig. 4, Table 3 "DC"): u = y_d / G(0), no sensor noise.

    The input passes through the ZOH-discretised amplifier part of ``model``
    (``model.split()[0]``, whose output is the drive) and a :class:`TubeActuator`.
    ``settle_periods`` are discarded, the loop width (:func:`loop_width_pct`) and the
    rms error e_rms (% of the 2A range, Table 3) are taken over ``measure_periods``.

    Parameters
    ----------
    model : PlantModel
        Nominal table model; G(0) = ``model.dc_gain()`` sets the input.
    hysteresis_config : dict, optional
        PI parameters for :class:`TubeActuator` (default: the shipped file).
    hysteresis_enabled : bool
        False: linear dynamics only (their own phase lag still opens a loop).
    frequency_hz, amplitude_um : float
        f and A of the filtered triangle y_d (10 Hz, 2 um in Fig. 4).
    sample_rate_hz : float
        fs of the simulation.
    settle_periods, measure_periods : int
        Periods discarded, then periods measured.
    truth_model : PlantModel, optional
        Plant actually simulated (amplifier and tube); default ``model``.
    block : int
        Block length for streaming (0: one shot). The result does not depend on it.

    """
    truth = model if truth_model is None else truth_model
    fs = float(sample_rate_hz)
    n_total = round((settle_periods + measure_periods) * fs / frequency_hz)
    t = np.arange(n_total) / fs
    y_d = filtered_triangle(t, frequency_hz, amplitude_um)
    u = y_d / model.dc_gain()
    amp = BlockFilter(truth.split()[0].sos(fs))
    tube = TubeActuator(truth, fs, hysteresis_enabled=hysteresis_enabled, hysteresis_config=hysteresis_config)
    step = n_total if block <= 0 else block
    drive = np.concatenate([amp.process(u[i:i + step]) for i in range(0, n_total, step)])
    y = np.concatenate([tube.process(drive[i:i + step]) for i in range(0, n_total, step)])
    start_s = settle_periods / frequency_hz
    keep = t >= start_s - 0.5 / fs
    width = loop_width_pct(t, y, frequency_hz, amplitude_um, start_s, measure_periods)
    rms = float(100.0 * np.sqrt(np.mean((y[keep] - y_d[keep]) ** 2)) / (2 * amplitude_um))
    return Fig4Result(t[keep], y_d[keep], y[keep], drive[keep], width, rms)
