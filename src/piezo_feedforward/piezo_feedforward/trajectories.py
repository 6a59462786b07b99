"""Desired trajectories y_d [um] as pure functions of the sample index.

Every trajectory answers ``samples(first_sample, n)`` with y_d[first_sample : first_sample + n],
computed from the sample index alone (no state), so any block is reproducible and consecutive
blocks are contiguous by construction. Periodic trajectories with a whole-sample period
(``period_samples``) are evaluated from ``n mod period_samples``: they repeat exactly, however
long the run, which is what the periodic (FFT) inverse and frequency-response identification
need. That period is the smallest whole-sample REPEAT, L = k fs / f samples for the smallest
whole number k of cycles (``cycles_per_period``; k <= 64) that makes it an integer: 75 Hz at
62.5 kS/s (the NI card's 1e8 / 1600) has no whole-sample cycle (833.33 samples) but repeats
every 3 cycles, L = 2500. Where fs / f is an integer, k = 1 and the period is one cycle.

The paper's trajectory (Sec. 3.1) is :class:`FilteredTriangle`: a ±2 um triangle wave filtered to
the first three components of its Fourier expansion. The default sample rate, 63 kHz, gives an
integer number of samples per cycle at every frequency of Table 3 (10, 25, ..., 250 Hz).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from piezo_model.defaults import SAMPLE_RATE_HZ as DEFAULT_SAMPLE_RATE_HZ

__all__ = [
    "DEFAULT_SAMPLE_RATE_HZ",
    "ArbitraryWaveform",
    "Chirp",
    "FilteredTriangle",
    "Multisine",
    "Ramp",
    "Sine",
    "Staircase",
    "Trajectory",
    "make_trajectory",
    "whole_sample_repeat",
]


def _check_rate(sample_rate_hz) -> float:
    fs = float(sample_rate_hz)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"sample_rate_hz must be positive and finite, got {sample_rate_hz!r}")
    return fs


def _check_finite(name: str, value) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


#: Most cycles a whole-sample repeat may span (a longer repeat is not worth a period).
MAX_CYCLES_PER_PERIOD = 64


def whole_sample_repeat(frequency_hz: float, sample_rate_hz: float,
                        max_cycles: int = MAX_CYCLES_PER_PERIOD) -> tuple[int, int] | None:
    """The smallest whole-sample repeat of a frequency: ``(L, k)`` with L = k fs / f an integer.

    k is the smallest number of whole cycles (1 .. ``max_cycles``) whose length is an integer
    number of samples (to 1e-9 relative); None if there is none. 75 Hz at 62 500 S/s: (2500, 3);
    at 63 000 S/s: (840, 1).
    """
    ratio = float(sample_rate_hz) / float(frequency_hz)   # samples per cycle
    for k in range(1, int(max_cycles) + 1):
        length = k * ratio
        n = round(length)
        if n >= 1 and abs(length - n) <= 1e-9 * length:
            return int(n), k
    return None


def _integer_period(frequency_hz: float, sample_rate_hz: float) -> tuple[int | None, int]:
    """``(period_samples, cycles_per_period)``: the whole-sample repeat, or (None, 1) if there is none."""
    repeat = whole_sample_repeat(frequency_hz, sample_rate_hz)
    return repeat if repeat is not None else (None, 1)


class Trajectory:
    """Common interface: ``samples(first_sample, n) -> ndarray`` [um].

    Attributes
    ----------
    sample_rate_hz : float
        Sample rate the sample index refers to.
    period_samples : int or None
        Exact integer period: the smallest whole-sample repeat (``cycles_per_period`` cycles of
        the fundamental), or None if the trajectory is not periodic on the sample grid.
    cycles_per_period : int
        Cycles k of the fundamental in one period (1 unless fs / f is not an integer; 1 for
        trajectories defined by their period: multisine, chirp, file).
    max_frequency_hz : float
        Highest frequency the trajectory contains (by design).

    """

    sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ
    period_samples: int | None = None
    cycles_per_period: int = 1
    max_frequency_hz: float = 0.0

    def samples(self, first_sample: int, n: int) -> np.ndarray:
        """y_d at sample indices ``first_sample .. first_sample + n - 1`` [um]."""
        if int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        if int(first_sample) != first_sample:
            raise ValueError(f"first_sample must be an integer, got {first_sample!r}")
        idx = np.arange(int(n), dtype=np.int64) + np.int64(first_sample)
        return self._at(idx)

    def one_period(self) -> np.ndarray:
        """Samples 0 .. period_samples - 1: one whole-sample repeat (``cycles_per_period`` cycles)."""
        if self.period_samples is None:
            raise ValueError(f"{type(self).__name__} has no integer period (no whole-sample repeat within "
                             f"{MAX_CYCLES_PER_PERIOD} cycles) at {self.sample_rate_hz} Hz")
        return self.samples(0, self.period_samples)

    def _at(self, idx: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class _TableTrajectory(Trajectory):
    """A trajectory stored as one period and played periodically (index mod period)."""

    _table: np.ndarray

    def _at(self, idx):
        return self._table[np.mod(idx, len(self._table))].copy()


class _PhaseTrajectory(Trajectory):
    """Helper: phase in cycles of a base frequency, exact modulo the whole-sample repeat."""

    frequency_hz: float

    def _cycles(self, idx: np.ndarray) -> np.ndarray:
        if self.period_samples is not None:
            # Fraction of a cycle, k (n mod L) / L mod 1, in integers until the one division:
            # exact periodicity over L, no precision loss on long runs (k = 1: (n mod L) / L).
            p = self.period_samples
            return np.mod(self.cycles_per_period * np.mod(idx, p), p) / p
        return np.mod(idx * (self.frequency_hz / self.sample_rate_hz), 1.0)


class FilteredTriangle(_PhaseTrajectory):
    """Triangle wave filtered to its first ``harmonics`` odd Fourier components (paper Sec. 3.1).

    y_d(t) = A / S * sum_{k=0}^{N-1} (-1)^k sin((2k+1) w t) / (2k+1)^2 + offset,
    S = sum_k 1 / (2k+1)^2, so that the peak is exactly ±A (every term is extreme at w t = pi/2).
    Starts at the offset, rising.

    Parameters
    ----------
    frequency_hz : float
        Fundamental f [Hz], > 0.
    amplitude_um : float
        Peak A [um] (paper: 2).
    offset_um : float
        Constant added [um].
    harmonics : int
        Number N of odd harmonics kept (paper: 3, i.e. f, 3f, 5f).
    sample_rate_hz : float
        Sample rate [Hz]; the highest harmonic (2N-1) f must be below Nyquist.

    """

    def __init__(self, frequency_hz: float, amplitude_um: float = 2.0, offset_um: float = 0.0,
                 harmonics: int = 3, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        self.sample_rate_hz = _check_rate(sample_rate_hz)
        self.frequency_hz = _check_finite("frequency_hz", frequency_hz)
        if self.frequency_hz <= 0:
            raise ValueError(f"frequency_hz must be > 0, got {frequency_hz!r}")
        if int(harmonics) != harmonics or harmonics < 1:
            raise ValueError(f"harmonics must be an integer >= 1, got {harmonics!r}")
        self.harmonics = int(harmonics)
        self.amplitude_um = _check_finite("amplitude_um", amplitude_um)
        self.offset_um = _check_finite("offset_um", offset_um)
        self.max_frequency_hz = (2 * self.harmonics - 1) * self.frequency_hz
        if self.max_frequency_hz >= self.sample_rate_hz / 2:
            raise ValueError(
                f"highest harmonic {2 * self.harmonics - 1} x {self.frequency_hz} Hz = {self.max_frequency_hz} Hz "
                f"is not below the Nyquist frequency {self.sample_rate_hz / 2} Hz")
        self.period_samples, self.cycles_per_period = _integer_period(self.frequency_hz, self.sample_rate_hz)
        k = np.arange(self.harmonics)
        self._orders = 2 * k + 1
        self._coeffs = (-1.0) ** k / self._orders**2
        self._coeffs *= self.amplitude_um / np.sum(1.0 / self._orders**2)

    def _at(self, idx):
        phase = 2 * np.pi * self._cycles(idx)
        return np.sin(np.multiply.outer(phase, self._orders)) @ self._coeffs + self.offset_um


class Sine(_PhaseTrajectory):
    """y_d = A sin(2 pi f t + phase) + offset [um]."""

    def __init__(self, frequency_hz: float, amplitude_um: float = 2.0, offset_um: float = 0.0,
                 phase_rad: float = 0.0, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        self.sample_rate_hz = _check_rate(sample_rate_hz)
        self.frequency_hz = _check_finite("frequency_hz", frequency_hz)
        if self.frequency_hz <= 0:
            raise ValueError(f"frequency_hz must be > 0, got {frequency_hz!r}")
        if self.frequency_hz >= self.sample_rate_hz / 2:
            raise ValueError(f"frequency {self.frequency_hz} Hz is not below Nyquist {self.sample_rate_hz / 2} Hz")
        self.amplitude_um = _check_finite("amplitude_um", amplitude_um)
        self.offset_um = _check_finite("offset_um", offset_um)
        self.phase_rad = _check_finite("phase_rad", phase_rad)
        self.max_frequency_hz = self.frequency_hz
        self.period_samples, self.cycles_per_period = _integer_period(self.frequency_hz, self.sample_rate_hz)

    def _at(self, idx):
        return self.amplitude_um * np.sin(2 * np.pi * self._cycles(idx) + self.phase_rad) + self.offset_um


class Multisine(_TableTrajectory):
    """Periodic multisine for identification: lines exactly on the FFT grid of its period.

    Parameters
    ----------
    f_min_hz, f_max_hz : float
        Band [Hz]; lines are grid bins k fs / P inside it (f_max below Nyquist).
    n_lines : int
        Number of lines, equally spaced on the grid (constant bin step) from the lowest bin in the
        band; at most the bins available.
    amplitude_um : float
        Peak of the signal [um] (the period is scaled so max |y_d - offset| equals it).
    period_samples : int, optional
        Period P; or give ``frequency_resolution_hz`` (P = round(fs / df)). Default 1 Hz resolution.
    phases : {'schroeder', 'random'}
        Schroeder phases phi_k = -pi k (k - 1) / n_lines (low crest factor for a flat spectrum),
        or uniform random phases from ``seed`` (crest-factor friendly on average, varies by seed).
    seed : int
        Seed for ``phases='random'``.

    """

    def __init__(self, f_min_hz: float, f_max_hz: float, n_lines: int, amplitude_um: float = 1.0,
                 period_samples: int | None = None, frequency_resolution_hz: float | None = None,
                 phases: str = "schroeder", seed: int = 0, offset_um: float = 0.0,
                 sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        fs = self.sample_rate_hz = _check_rate(sample_rate_hz)
        if period_samples is None:
            df = 1.0 if frequency_resolution_hz is None else _check_finite("frequency_resolution_hz",
                                                                           frequency_resolution_hz)
            if df <= 0:
                raise ValueError("frequency_resolution_hz must be > 0")
            period_samples = round(fs / df)
        elif frequency_resolution_hz is not None:
            raise ValueError("give period_samples or frequency_resolution_hz, not both")
        if int(period_samples) != period_samples or period_samples < 4:
            raise ValueError(f"period_samples must be an integer >= 4, got {period_samples!r}")
        p = self.period_samples = int(period_samples)
        f_min_hz, f_max_hz = _check_finite("f_min_hz", f_min_hz), _check_finite("f_max_hz", f_max_hz)
        if not 0 < f_min_hz <= f_max_hz:
            raise ValueError(f"need 0 < f_min_hz <= f_max_hz, got {f_min_hz}, {f_max_hz}")
        if f_max_hz >= fs / 2:
            raise ValueError(f"f_max_hz {f_max_hz} is not below Nyquist {fs / 2} Hz")
        bins = np.arange(math.ceil(f_min_hz * p / fs - 1e-9), math.floor(f_max_hz * p / fs + 1e-9) + 1)
        bins = bins[(bins >= 1) & (bins < p / 2)]
        if int(n_lines) != n_lines or n_lines < 1:
            raise ValueError(f"n_lines must be an integer >= 1, got {n_lines!r}")
        if len(bins) < n_lines:
            raise ValueError(f"only {len(bins)} grid lines (spacing {fs / p} Hz) lie in [{f_min_hz}, {f_max_hz}] Hz, "
                             f"asked for {n_lines}")
        # Equally spaced lines (a constant bin step), starting at the lowest bin in the band.
        step = 1 if n_lines == 1 else (len(bins) - 1) // (int(n_lines) - 1)
        self.line_bins = bins[0] + step * np.arange(int(n_lines))
        self.line_frequencies_hz = self.line_bins * fs / p
        k = np.arange(1, len(self.line_bins) + 1)
        if phases == "schroeder":
            phi = -np.pi * k * (k - 1) / len(k)   # Schroeder (1970), flat amplitude spectrum
        elif phases == "random":
            phi = np.random.default_rng(seed).uniform(-np.pi, np.pi, len(k))
        else:
            raise ValueError(f"phases must be 'schroeder' or 'random', got {phases!r}")
        spec = np.zeros(p // 2 + 1, complex)
        spec[self.line_bins] = np.exp(1j * phi)
        table = np.fft.irfft(spec, p)
        amplitude_um = _check_finite("amplitude_um", amplitude_um)
        self._table = table * (amplitude_um / np.max(np.abs(table))) + _check_finite("offset_um", offset_um)
        self.amplitude_um = amplitude_um
        self.max_frequency_hz = float(self.line_frequencies_hz[-1])
        self.crest_factor = float(np.max(np.abs(table)) / np.sqrt(np.mean(table**2)))


class Chirp(_TableTrajectory):
    """Swept sine from f0 to f1 over ``duration_s``, repeated periodically.

    y_d = A sin(phase(t)) + offset, starting at the offset. At each repeat the sweep restarts,
    so value and slope jump unless the sweep ends on a whole cycle: the repeat is for
    steady-state averaging, not for a smooth input.
    """

    def __init__(self, f0_hz: float, f1_hz: float, duration_s: float, amplitude_um: float = 1.0,
                 method: str = "logarithmic", offset_um: float = 0.0,
                 sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        fs = self.sample_rate_hz = _check_rate(sample_rate_hz)
        f0_hz, f1_hz = _check_finite("f0_hz", f0_hz), _check_finite("f1_hz", f1_hz)
        if f0_hz <= 0 or f1_hz <= 0:
            raise ValueError(f"chirp frequencies must be > 0, got {f0_hz}, {f1_hz}")
        if max(f0_hz, f1_hz) >= fs / 2:
            raise ValueError(f"chirp frequency {max(f0_hz, f1_hz)} Hz is not below Nyquist {fs / 2} Hz")
        duration_s = _check_finite("duration_s", duration_s)
        p = round(duration_s * fs)
        if p < 2:
            raise ValueError(f"duration_s {duration_s} is shorter than two samples")
        methods = {"log": "logarithmic", "logarithmic": "logarithmic", "linear": "linear"}
        if method not in methods:
            raise ValueError(f"method must be 'logarithmic' or 'linear', got {method!r}")
        self.method = methods[method]
        self.period_samples = int(p)
        t = np.arange(p) / fs
        # Imported on use, the one exception to imports at the top: scipy.signal costs the generator
        # node 0.8 s of its start-up (a third of it), and only the chirp needs it.
        import scipy.signal

        table = scipy.signal.chirp(t, f0_hz, p / fs, f1_hz, method=self.method, phi=-90.0)
        self._table = _check_finite("amplitude_um", amplitude_um) * table + _check_finite("offset_um", offset_um)
        self.f0_hz, self.f1_hz, self.duration_s = f0_hz, f1_hz, p / fs
        self.max_frequency_hz = max(f0_hz, f1_hz)


class ArbitraryWaveform(_TableTrajectory):
    """One period read from a file and played periodically.

    ``.npy``: a 1-D array of values, or an (n, 2) array of (time_s, value_um). ``.csv`` (or any
    other text): one column of values, or two columns ``time_s, value_um`` (a non-numeric header
    line is skipped). With a time column its step must equal 1 / sample_rate_hz (1e-6 relative)
    and be uniform: the waveform is not resampled, a mismatch is refused.

    Parameters
    ----------
    path : str or Path
        File to read.
    sample_rate_hz : float
        Rate the samples are played at [Hz].
    scale, offset_um : float
        y_d = scale * value + offset_um.
    energy_fraction : float
        ``max_frequency_hz`` is the lowest frequency below which this fraction of the
        (mean-removed) energy lies.

    """

    def __init__(self, path, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ, scale: float = 1.0,
                 offset_um: float = 0.0, energy_fraction: float = 1 - 1e-6):
        fs = self.sample_rate_hz = _check_rate(sample_rate_hz)
        self.path = Path(path).expanduser()
        if not self.path.is_file():
            raise ValueError(f"waveform file {str(self.path)!r} does not exist")
        try:
            if self.path.suffix == ".npy":
                data = np.load(self.path, allow_pickle=False)
            else:
                data = _read_text_columns(self.path)
        except (OSError, ValueError) as exc:
            raise ValueError(f"waveform file {str(self.path)!r}: cannot read numbers ({exc})") from None
        data = np.asarray(data, dtype=float)
        if data.ndim == 2 and data.shape[1] == 1:
            data = data[:, 0]
        if data.ndim == 2 and data.shape[1] == 2:
            t, values = data[:, 0], data[:, 1]
            if len(t) >= 2:
                dt = np.diff(t)
                if not np.allclose(dt, 1.0 / fs, rtol=1e-6, atol=0):
                    raise ValueError(
                        f"waveform file {str(self.path)!r}: time step {np.median(dt)} s (range {dt.min()}..{dt.max()}) "
                        f"does not match the sample rate {fs} Hz (step {1 / fs} s); resample it first")
        elif data.ndim == 1:
            values = data
        else:
            raise ValueError(f"waveform file {str(self.path)!r}: expected one column or two columns (time, value), "
                             f"got shape {data.shape}")
        if len(values) < 1:
            raise ValueError(f"waveform file {str(self.path)!r} holds no samples")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"waveform file {str(self.path)!r} holds non-finite values")
        self._table = _check_finite("scale", scale) * values + _check_finite("offset_um", offset_um)
        self.period_samples = len(values)
        power = np.abs(np.fft.rfft(self._table - np.mean(self._table)))**2
        cum = np.cumsum(power)
        if cum[-1] > 0:
            k = int(np.searchsorted(cum, energy_fraction * cum[-1]))
            self.max_frequency_hz = k * fs / len(values)
        else:
            self.max_frequency_hz = 0.0


def _raised(x: np.ndarray) -> np.ndarray:
    """Raised-cosine step 0 -> 1 over x in [0, 1] (zero slope at both ends)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))


class Ramp(_PhaseTrajectory):
    """Saw for the slow axis of a raster: a linear rise from offset - A to offset + A, then a smooth return.

    Over one period the first ``1 - flyback_fraction`` rises linearly; the rest returns to the start
    along a raised cosine (zero slope at its ends), so the flyback does not step.
    """

    def __init__(self, frequency_hz: float, amplitude_um: float = 2.0, offset_um: float = 0.0,
                 flyback_fraction: float = 0.1, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        self.sample_rate_hz = _check_rate(sample_rate_hz)
        self.frequency_hz = _check_finite("frequency_hz", frequency_hz)
        if self.frequency_hz <= 0 or self.frequency_hz >= self.sample_rate_hz / 2:
            raise ValueError(f"frequency_hz must be in (0, Nyquist), got {frequency_hz!r}")
        self.amplitude_um = _check_finite("amplitude_um", amplitude_um)
        self.offset_um = _check_finite("offset_um", offset_um)
        self.flyback_fraction = _check_finite("flyback_fraction", flyback_fraction)
        if not 0 < self.flyback_fraction < 1:
            raise ValueError(f"flyback_fraction must be in (0, 1), got {flyback_fraction!r}")
        self.period_samples, self.cycles_per_period = _integer_period(self.frequency_hz, self.sample_rate_hz)
        # The flyback's raised cosine has its energy below about 1 / (flyback time).
        self.max_frequency_hz = self.frequency_hz / self.flyback_fraction

    def _at(self, idx):
        phase = self._cycles(idx)
        rise = 1.0 - self.flyback_fraction
        up = -1.0 + 2.0 * phase / rise
        down = 1.0 - 2.0 * _raised((phase - rise) / self.flyback_fraction)
        return self.offset_um + self.amplitude_um * np.where(phase < rise, up, down)


class Staircase(_PhaseTrajectory):
    """Line-by-line slow axis of a raster: ``steps`` levels from offset - A to offset + A per period.

    Level j (0 .. steps-1) is held for one step of the period; the move to the next level (and from
    the last back to the first) takes the last ``flyback_fraction`` of a step, along a raised cosine.
    """

    def __init__(self, frequency_hz: float, steps: int = 64, amplitude_um: float = 2.0, offset_um: float = 0.0,
                 flyback_fraction: float = 0.1, sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ):
        self.sample_rate_hz = _check_rate(sample_rate_hz)
        self.frequency_hz = _check_finite("frequency_hz", frequency_hz)
        if self.frequency_hz <= 0 or self.frequency_hz >= self.sample_rate_hz / 2:
            raise ValueError(f"frequency_hz must be in (0, Nyquist), got {frequency_hz!r}")
        if int(steps) != steps or steps < 2:
            raise ValueError(f"steps must be an integer >= 2, got {steps!r}")
        self.steps = int(steps)
        self.amplitude_um = _check_finite("amplitude_um", amplitude_um)
        self.offset_um = _check_finite("offset_um", offset_um)
        self.flyback_fraction = _check_finite("flyback_fraction", flyback_fraction)
        if not 0 < self.flyback_fraction < 1:
            raise ValueError(f"flyback_fraction must be in (0, 1), got {flyback_fraction!r}")
        self.period_samples, self.cycles_per_period = _integer_period(self.frequency_hz, self.sample_rate_hz)
        self.max_frequency_hz = self.frequency_hz * self.steps / self.flyback_fraction

    def _at(self, idx):
        pos = self._cycles(idx) * self.steps
        j = np.floor(pos)
        frac = pos - j
        levels = -1.0 + 2.0 * np.arange(self.steps + 1) / (self.steps - 1)
        levels[-1] = -1.0   # the last step moves back to the first level
        ji = j.astype(np.int64)
        hold = 1.0 - self.flyback_fraction
        w = _raised((frac - hold) / self.flyback_fraction)
        value = levels[ji] + (levels[ji + 1] - levels[ji]) * w
        return self.offset_um + self.amplitude_um * value


def _read_text_columns(path: Path) -> np.ndarray:
    """Numbers from a CSV / whitespace text file; one non-numeric header line is allowed."""
    first = path.read_text().lstrip().split("\n", 2)
    delimiter = "," if any("," in line for line in first[:2]) else None
    try:
        return np.loadtxt(path, delimiter=delimiter, ndmin=1)
    except ValueError:
        return np.loadtxt(path, delimiter=delimiter, ndmin=1, skiprows=1)


_KINDS = {
    "triangle": FilteredTriangle,
    "sine": Sine,
    "multisine": Multisine,
    "chirp": Chirp,
    "file": ArbitraryWaveform,
    "ramp": Ramp,
    "staircase": Staircase,
}


def make_trajectory(kind: str, **params) -> Trajectory:
    """Build a trajectory by name: 'triangle', 'sine', 'multisine', 'chirp', 'file', 'ramp' or 'staircase'.

    ``params`` are the constructor's keyword arguments; an unknown kind or parameter
    raises ValueError naming it.
    """
    try:
        cls = _KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown trajectory kind {kind!r}; choose one of {sorted(_KINDS)}") from None
    try:
        return cls(**params)
    except TypeError as exc:
        raise ValueError(f"trajectory {kind!r}: {exc}") from None
