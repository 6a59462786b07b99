"""Linear models of the tube's vibrational dynamics (paper eq. 9, Tables 1 and 2).

A model file is YAML with ``gain`` (k_i), ``zeros_rad_s`` (z_i,m) and ``poles_rad_s``
(p_i,n) as ``[real, imag]`` pairs in rad/s, so that

    G_i(s) = k_i * prod_m (s - z_i,m) / prod_n (s - p_i,n)          (eq. 9)

maps ``amplifier_input`` [V] to ``measured_position`` [um]. An ``amplifier`` section
names the poles (and static gain) that belong to the amplifier rather than the tube;
:meth:`PlantModel.split` separates the two so each emulator simulates only its part.

Models are handed out as python-control objects; discretisation is zero-order hold
(the DAQ holds each sample), so that a discrete inverse of a discretised model is
exact on the sampled signal.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg
import yaml

if TYPE_CHECKING:
    import control

__all__ = ["PlantModel", "discretize_zpk", "load_model", "shipped_models", "zoh_sos", "zoh_zpk",
           "zpk_transfer_function"]

_PACKAGE_MODELS = "piezo_model.models"


def _complex_list(pairs, what: str) -> np.ndarray:
    arr = np.asarray(pairs if pairs is not None else [], dtype=float).reshape(-1, 2)
    values = arr[:, 0] + 1j * arr[:, 1]
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{what}: every entry must be a finite [real, imag] pair")
    # Real-coefficient polynomials need conjugate pairs.
    if not np.allclose(np.sort_complex(values), np.sort_complex(values.conj())):
        raise ValueError(f"{what}: complex entries must come in conjugate pairs")
    return values


def _pairs(values: np.ndarray) -> list[list[float]]:
    return [[float(v.real), float(v.imag)] for v in values]


@dataclasses.dataclass(frozen=True)
class PlantModel:
    """Zero-pole-gain model of eq. 9 plus the amplifier/tube partition.

    Parameters
    ----------
    name : str
        Identifier, e.g. ``table1_voltage``.
    drive : str
        ``voltage`` or ``charge``: the amplifier the model was measured with.
    gain : float
        k_i of eq. 9.
    zeros, poles : ndarray of complex
        z_i,m and p_i,n in rad/s.
    amplifier_gain : float
        Static gain of the amplifier: V/V (voltage) or C/V (C_s of eq. 5).
    amplifier_poles : ndarray of complex
        Poles of ``poles`` that belong to the amplifier (its own bandwidth).
    input_unit, output_unit, drive_unit : str
        Units of ``amplifier_input``, ``measured_position`` and ``drive``.

    """

    name: str
    drive: str
    gain: float
    zeros: np.ndarray
    poles: np.ndarray
    amplifier_gain: float = 1.0
    amplifier_poles: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, complex))
    input_unit: str = "V"
    output_unit: str = "um"
    drive_unit: str = "V"

    def __post_init__(self):
        if self.drive not in ("voltage", "charge"):
            raise ValueError(f"model {self.name!r}: drive must be 'voltage' or 'charge', got {self.drive!r}")
        if not np.isfinite(self.gain) or self.gain == 0:
            raise ValueError(f"model {self.name!r}: gain must be finite and non-zero")
        if len(self.zeros) > len(self.poles):
            raise ValueError(f"model {self.name!r}: more zeros than poles (improper)")
        if np.any(self.poles.real >= 0):
            raise ValueError(f"model {self.name!r}: every pole must be stable (real part < 0)")
        if not np.isfinite(self.amplifier_gain) or self.amplifier_gain <= 0:
            raise ValueError(f"model {self.name!r}: amplifier gain must be positive")
        for p in self.amplifier_poles:
            if np.min(np.abs(self.poles - p)) > 1e-6 * max(1.0, abs(p)):
                raise ValueError(f"model {self.name!r}: amplifier pole {p} is not one of the poles")

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_dict(cls, data: dict, name: str | None = None) -> PlantModel:
        """Build a model from the parsed YAML mapping of a model file."""
        try:
            amp = data.get("amplifier") or {}
            return cls(
                name=str(data.get("name", name or "model")),
                drive=str(data["drive"]),
                gain=float(data["gain"]),
                zeros=_complex_list(data.get("zeros_rad_s"), "zeros_rad_s"),
                poles=_complex_list(data["poles_rad_s"], "poles_rad_s"),
                amplifier_gain=float(amp.get("gain", 1.0)),
                amplifier_poles=_complex_list(amp.get("poles_rad_s"), "amplifier.poles_rad_s"),
                input_unit=str(data.get("input_unit", "V")),
                output_unit=str(data.get("output_unit", "um")),
                drive_unit=str(amp.get("drive_unit", "V" if data["drive"] == "voltage" else "C")),
            )
        except KeyError as exc:
            raise ValueError(f"model file {name or ''}: missing key {exc}") from None

    def to_dict(self) -> dict:
        """The YAML mapping :meth:`from_dict` reads back."""
        return {
            "name": self.name,
            "drive": self.drive,
            "input_unit": self.input_unit,
            "output_unit": self.output_unit,
            "gain": float(self.gain),
            "zeros_rad_s": _pairs(self.zeros),
            "poles_rad_s": _pairs(self.poles),
            "amplifier": {
                "gain": float(self.amplifier_gain),
                "drive_unit": self.drive_unit,
                "poles_rad_s": _pairs(self.amplifier_poles),
            },
        }

    def save(self, path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    # ------------------------------------------------------------- LTI objects
    def transfer_function(self) -> control.TransferFunction:
        """G_i(s) of eq. 9 as a continuous-time python-control object."""
        return zpk_transfer_function(self.zeros, self.poles, self.gain)

    def dc_gain(self) -> float:
        """G(0) in output units per input unit (um/V)."""
        return float(np.real(self.gain * np.prod(-self.zeros) / np.prod(-self.poles)))

    def frequency_response(self, f_hz) -> np.ndarray:
        """G(j 2 pi f), evaluated from the factored form (accurate at any order)."""
        s = 2j * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float))
        num = self.gain * np.prod(s[:, None] - self.zeros[None, :], axis=1)
        den = np.prod(s[:, None] - self.poles[None, :], axis=1)
        return num / den

    def zoh_frequency_response(self, f_hz, sample_rate: float) -> np.ndarray:
        """Response of the ZOH-discretised model at e^{j 2 pi f / fs}."""
        z, p, k = zoh_zpk(self.zeros, self.poles, self.gain, sample_rate)
        w = 2 * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float)) / sample_rate
        zw = np.exp(1j * w)
        h = k * np.prod(zw[:, None] - z[None, :], axis=1) / np.prod(zw[:, None] - p[None, :], axis=1)
        return h

    def sos(self, sample_rate: float, hold: str = "zoh") -> np.ndarray:
        """Discretisation as second-order sections: ``hold='zoh'`` (DAQ-driven) or ``'foh'``.

        See :func:`discretize_zpk` for which hold fits which part of the chain.
        """
        return zoh_sos(self.zeros, self.poles, self.gain, sample_rate, hold)

    # --------------------------------------------------------------- partition
    def split(self) -> tuple[PlantModel, PlantModel]:
        """Separate the amplifier's part from the tube's.

        Returns ``(amplifier, tube)`` with ``amplifier(0) = amplifier_gain`` and
        ``amplifier(s) * tube(s) = G(s)``. The amplifier part has no zeros; the tube
        part keeps every zero and the remaining poles.
        """
        remaining = list(self.poles)
        for p in self.amplifier_poles:
            remaining.pop(int(np.argmin(np.abs(np.asarray(remaining) - p))))
        amp_poles = np.asarray(self.amplifier_poles, complex)
        amp_k = self.amplifier_gain * float(np.real(np.prod(-amp_poles))) if len(amp_poles) else self.amplifier_gain
        amp = dataclasses.replace(self, name=self.name + ":amplifier", gain=amp_k, zeros=np.zeros(0, complex),
                                  poles=amp_poles, amplifier_poles=amp_poles, output_unit=self.drive_unit)
        tube = dataclasses.replace(self, name=self.name + ":tube", gain=self.gain / amp_k, poles=np.asarray(remaining),
                                   amplifier_gain=1.0, amplifier_poles=np.zeros(0, complex), input_unit=self.drive_unit)
        return amp, tube

    def perturbed(self, resonance_shift: float = 0.0, damping_scale: float = 1.0,
                  gain_error: float = 0.0) -> PlantModel:
        """A model with its lightly damped (tube) modes moved, for truth-versus-model studies.

        Parameters
        ----------
        resonance_shift : float
            Relative change of the natural frequency |p| of every lightly damped pole
            and zero pair (damping ratio < 0.2, so the tube's modes and its zero pair,
            not the amplifier's poles), e.g. 0.02 for +2 %.
        damping_scale : float
            Factor on the damping ratio of those pairs.
        gain_error : float
            Relative error of the DC gain, e.g. -0.03 for 3 % low.

        """
        if damping_scale <= 0 or not np.isfinite(damping_scale):
            raise ValueError("damping_scale must be positive")
        if resonance_shift <= -1 or not np.isfinite(resonance_shift):
            raise ValueError("resonance_shift must be > -1")

        def move(roots):
            out = []
            for r in roots:
                wn = abs(r)
                zeta = -r.real / wn if wn > 0 else 1.0
                if np.iscomplex(r) and 0 < zeta < 0.2:
                    wn2 = wn * (1 + resonance_shift)
                    zeta2 = zeta * damping_scale
                    r = complex(-zeta2 * wn2, np.sign(r.imag) * wn2 * np.sqrt(max(0.0, 1 - zeta2**2)))
                out.append(r)
            return np.asarray(out, complex)

        zeros, poles = move(self.zeros), move(self.poles)
        # Keep the DC gain (times 1 + gain_error), so only the dynamics move.
        k0 = self.dc_gain() * (1 + gain_error)
        gain = k0 * np.real(np.prod(-poles) / np.prod(-zeros)) if len(zeros) else k0 * np.real(np.prod(-poles))
        amp_poles = move(self.amplifier_poles)
        return dataclasses.replace(self, name=self.name + ":perturbed", gain=float(gain), zeros=zeros,
                                   poles=poles, amplifier_poles=amp_poles)


def zpk_transfer_function(zeros, poles, gain) -> control.TransferFunction:
    """K prod(s - z) / prod(s - p) as a continuous-time python-control TransferFunction."""
    # Imported on use: python-control costs ~1.3 s at import, and no node needs it at run time
    # (they stream second-order sections); analyses and tests do.
    import control

    num = gain * np.real(np.poly(zeros)) if len(zeros) else np.array([gain])
    return control.tf(num, np.real(np.poly(poles)))


def zoh_zpk(zeros, poles, gain, sample_rate: float):
    """Zero-order-hold discretisation of a zero-pole-gain model, as discrete (z, p, k).

    The DAQ holds each output sample, so ZOH is exact for the part of the chain it
    drives. See :func:`discretize_zpk`.
    """
    return discretize_zpk(zeros, poles, gain, sample_rate, hold="zoh")


def discretize_zpk(zeros, poles, gain, sample_rate: float, hold: str = "zoh"):
    """Discretise a zero-pole-gain model for an input held ``'zoh'`` or interpolated ``'foh'``.

    ``'zoh'``: the input is constant between samples (a DAQ output).
    ``'foh'``: the input moves linearly between samples (the triangle hold): the right
    reconstruction of a smooth continuous signal known by its samples, such as an
    amplifier's output, so that ZOH amplifier x FOH tube matches ZOH of the cascade
    (within 0.6 deg and 0.25 dB at 5 kHz at 63 kS/s; holding twice would add a second
    half-sample delay, 17 deg at 5 kHz).

    Built from the modal (partial-fraction) form, which stays well conditioned where
    the expanded polynomials of a sixth-order model (coefficients from 1 to 1e23) would
    lose digits: poles map exactly to exp(p T); the input matrix of each mode is the
    integral of exp(p (T - tau)) against the hold's basis functions; the zeros, sampling
    zeros included, are the finite transmission zeros of that realisation (a generalised
    eigenvalue problem). Poles must be distinct and non-zero (true of every stable model
    here).
    """
    if not sample_rate > 0:
        raise ValueError("sample_rate must be positive")
    if hold not in ("zoh", "foh"):
        raise ValueError(f"hold must be 'zoh' or 'foh', got {hold!r}")
    zeros = np.asarray(zeros, complex)
    poles = np.asarray(poles, complex)
    if len(np.unique(np.round(poles, 9))) != len(poles) or np.any(poles == 0):
        raise ValueError("discretize_zpk needs distinct, non-zero poles")
    t = 1.0 / sample_rate
    others = poles[:, None] - poles[None, :]
    np.fill_diagonal(others, 1.0)
    residues = gain * np.prod(poles[:, None] - zeros[None, :], axis=1) / np.prod(others, axis=1)
    direct = gain if len(zeros) == len(poles) else 0.0
    p_d = np.exp(poles * t)
    g0 = (p_d - 1.0) / poles  # integral of exp(p (T - tau)) over one sample
    if hold == "zoh":
        b_d = g0
    else:
        # x[k+1] = Phi x[k] + G_a u[k] + G_b u[k+1]; the state xi = x - G_b u makes it causal:
        # xi[k+1] = Phi xi[k] + (Phi G_b + G_a) u[k],  y = c xi + (c G_b + d) u.
        g_b = g0 - (p_d * (poles * t - 1.0) + 1.0) / (poles**2 * t)
        g_a = g0 - g_b
        b_d = p_d * g_b + g_a
        direct = direct + np.sum(residues * g_b)
    n = len(poles)
    # Balance each mode (|b_i| = |c_i|, same product) and normalise the output: the
    # transfer function is unchanged and the eigenvalue problem is well scaled.
    weight = residues * b_d
    scale = np.max(np.abs(weight)) if np.any(weight) else 1.0
    b_bal = np.sqrt(weight / scale)
    c_bal = np.where(b_bal != 0, weight / scale / np.where(b_bal != 0, b_bal, 1.0), 0.0)
    big_m = np.block([[np.diag(p_d), b_bal[:, None]], [c_bal[None, :], np.full((1, 1), direct / scale, complex)]])
    big_n = np.zeros((n + 1, n + 1))
    big_n[:n, :n] = np.eye(n)
    ev = scipy.linalg.eigvals(big_m, big_n)
    z_d = ev[np.isfinite(ev) & (np.abs(ev) < 1e8)]
    z_d = _conjugate_pairs(z_d)
    # Gain from the modal form at a point on the unit circle near DC.
    z_ref = np.exp(1e-3j)
    h_ref = np.sum(residues * b_d / (z_ref - p_d)) + direct
    k_d = float(np.real(h_ref * np.prod(z_ref - p_d) / np.prod(z_ref - z_d)))
    return z_d, p_d, k_d


def _conjugate_pairs(roots: np.ndarray) -> np.ndarray:
    """Make numerically computed roots of a real polynomial exact conjugate pairs.

    Each root is matched with the nearest conjugate of another; matched pairs are
    averaged, unmatched roots must be (numerically) real and are snapped to the axis.
    """
    pending = list(np.asarray(roots, complex))
    out: list[complex] = []
    while pending:
        r = pending.pop(0)
        scale = max(1.0, abs(r))
        if pending:
            j = int(np.argmin(np.abs(np.asarray(pending) - np.conj(r))))
            mismatch = abs(pending[j] - np.conj(r))
            # A partner if it is much closer to conj(r) than r is to the real axis.
            if mismatch <= 1e-3 * scale and abs(r.imag) > 10 * mismatch:
                m = 0.5 * (r + np.conj(pending.pop(j)))
                out += [m, np.conj(m)]
                continue
        # No partner: a root of a real polynomial without a conjugate is real.
        if abs(r.imag) > 1e-2 * scale:
            raise ValueError(f"root {r} has no conjugate partner")
        out.append(complex(r.real, 0.0))
    real = [r.real for r in out if r.imag == 0]
    cplx = [r for r in out if r.imag != 0]
    return np.concatenate([np.asarray(real, float), np.asarray(cplx, complex)]) if cplx else np.asarray(real, float)


def zoh_sos(zeros, poles, gain, sample_rate: float, hold: str = "zoh") -> np.ndarray:
    """Discretisation (zero-order hold by default) as second-order sections (for ``sosfilt``).

    scipy's ``zpk2sos`` pads missing zeros at z = 0, which drops the delay of a
    strictly proper model (positive powers of z); it is put back as pure-delay
    sections, so ``sosfilt`` reproduces :func:`discretize_zpk` sample for sample.
    """
    # Imported on use: scipy.signal costs 0.9 s at import, and the feedforward node, which loads
    # its model through this module, never needs sections (the amplifier and simulator do).
    import scipy.signal

    z, p, k = discretize_zpk(zeros, poles, gain, sample_rate, hold)
    sos = scipy.signal.zpk2sos(z, p, k)
    delay = len(p) - len(z)
    rows = [sos] + [np.array([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0]])] * (delay // 2)
    if delay % 2:
        rows.append(np.array([[0.0, 1.0, 0.0, 1.0, 0.0, 0.0]]))
    return np.vstack(rows)


def shipped_models() -> list[str]:
    """Names of the model files shipped with the package (Tables 1 and 2)."""
    return sorted(p.name[:-5] for p in resources.files(_PACKAGE_MODELS).iterdir() if p.name.endswith(".yaml"))


def load_model(name_or_path: str) -> PlantModel:
    """Load a model file by path, or by the name of a shipped one (``table1_voltage``)."""
    path = Path(name_or_path).expanduser()
    if path.suffix not in (".yaml", ".yml") or not path.exists():
        candidate = resources.files(_PACKAGE_MODELS) / f"{Path(name_or_path).stem}.yaml"
        if not candidate.is_file():
            raise FileNotFoundError(
                f"model {name_or_path!r}: no such file, and not one of the shipped models {shipped_models()}")
        text, label = candidate.read_text(), candidate.name
    else:
        text, label = path.read_text(), str(path)
    data = yaml.safe_load(text)
    if not isinstance(data, dict):
        raise ValueError(f"model file {label}: expected a YAML mapping")
    return PlantModel.from_dict(data, name=Path(label).stem)
