"""What the tip of a scanning probe touches: a sample's height h(x, y) [um], and the z signal that reads it.

A raster scan (``piezo_feedforward.raster``) moves the tube in x and y; the microscope's image is
the height of the sample at the tip's *true* position, as its z loop and z sensor report it. This
module holds both halves, pure numpy:

- samples, each answering ``height_um(x_um, y_um)`` for arrays of any (broadcastable) shape:
  :class:`Grating` (square pits or pillars on a 2-D lattice, as on commercial calibration
  gratings), :class:`Steps` (terraces) and :class:`HeightMap` (any height map, from an array, a
  ``.npy`` or a Gwyddion ``.gwy`` file);
- :class:`TopographyProbe`: the topography signal of one stream of tip positions, with an optional
  first-order z loop (bandwidth B: the image's streaks at high line rates) and white z noise.
  Blocks carry their state, so a stream of blocks equals one long array bit for bit.

Coordinates are the tube's, in um, the same as ``desired_position`` and ``measured_position``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["MAX_COUPLING", "Grating", "HeightMap", "Sample", "Steps", "TopographyProbe", "make_sample"]

M_TO_UM = 1e6
#: Largest cross-coupling taken: a tube scanner's is a few % (electrodes a degree or two off square).
MAX_COUPLING = 0.5


def _finite(name: str, value) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _positive(name: str, value) -> float:
    value = _finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


def _coupling(name: str, value) -> float:
    value = _finite(name, value)
    if abs(value) > MAX_COUPLING:
        raise ValueError(f"{name} must be within +-{MAX_COUPLING} (a fraction of the other axis' motion), "
                         f"got {value!r}")
    return value


def _pair(name: str, value) -> tuple[float, float]:
    """A scalar (both axes) or an (x, y) pair, finite."""
    arr = np.broadcast_to(np.asarray(value, dtype=float), (2,))
    return _finite(f"{name}[0]", arr[0]), _finite(f"{name}[1]", arr[1])


class Sample:
    """Common interface: ``height_um(x_um, y_um) -> ndarray`` [um], vectorised (numpy broadcasting)."""

    def height_um(self, x_um, y_um) -> np.ndarray:
        x, y = np.broadcast_arrays(np.asarray(x_um, dtype=float), np.asarray(y_um, dtype=float))
        return self._height(x, y)

    def _height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class Grating(Sample):
    """Square pits (or pillars) on a rectangular lattice: a 2-D calibration grating.

    A feature (a square, side ``duty_cycle`` x pitch on each axis) is centred on every lattice point
    ``origin + (m p_x, n p_y)``; the surface outside the features is at height 0, a pit's floor at
    -depth, a pillar's top at +depth. Along a line through a row of features the profile is a
    square wave of the pitch with the given duty cycle, so its edges (where the height crosses half
    depth) lie at ``origin +- duty p / 2 + k p``: :meth:`edges_um` lists them for the metrics.

    The defaults suit this tube's +-2 um range (Table 3's trajectories): a 1 um pitch, 50 % duty
    cycle and 100 nm deep pits, centred on whole micrometres, put 4 pitches and 8 edges into a
    4 um scan on each axis, the outermost 0.25 um inside the scan's ends. Commercial gratings of
    this kind have 10 um or 3 um pitches and 20 nm to 1.5 um steps; a 10 um pitch would not fit.

    Parameters
    ----------
    pitch_um : float or (float, float)
        Lattice period p [um], one value or (p_x, p_y).
    duty_cycle : float
        Feature side / pitch, in (0, 1), on both axes.
    depth_um : float
        Step height [um], > 0.
    kind : {'pits', 'pillars'}
        Features below (pits) or above (pillars) the surrounding surface.
    origin_um : float or (float, float)
        Centre of one feature [um].

    """

    def __init__(self, pitch_um=1.0, duty_cycle: float = 0.5, depth_um: float = 0.1, kind: str = "pits",
                 origin_um=0.0):
        self.pitch_um = _pair("pitch_um", pitch_um)
        if min(self.pitch_um) <= 0:
            raise ValueError(f"pitch_um must be > 0, got {pitch_um!r}")
        self.duty_cycle = _finite("duty_cycle", duty_cycle)
        if not 0 < self.duty_cycle < 1:
            raise ValueError(f"duty_cycle must be in (0, 1), got {duty_cycle!r}")
        self.depth_um = _positive("depth_um", depth_um)
        if kind not in ("pits", "pillars"):
            raise ValueError(f"kind must be 'pits' or 'pillars', got {kind!r}")
        self.kind = kind
        self.origin_um = _pair("origin_um", origin_um)
        self.feature_height_um = -self.depth_um if kind == "pits" else self.depth_um

    @property
    def levels_um(self) -> tuple[float, float]:
        """(lower, upper) height of the two levels [um]."""
        return (min(0.0, self.feature_height_um), max(0.0, self.feature_height_um))

    def _inside(self, u: np.ndarray, axis: int) -> np.ndarray:
        p = self.pitch_um[axis]
        # Distance to the nearest feature centre along this axis, in [-p/2, p/2).
        d = np.mod(u - self.origin_um[axis] + p / 2, p) - p / 2
        return np.abs(d) < self.duty_cycle * p / 2

    def _height(self, x, y):
        return np.where(self._inside(x, 0) & self._inside(y, 1), self.feature_height_um, 0.0)

    def edges_um(self, axis: str, lo_um: float, hi_um: float) -> tuple[np.ndarray, np.ndarray]:
        """Edge positions in (lo, hi) along ``axis`` ('x' or 'y') and their polarity.

        Polarity +1: the height rises there with increasing coordinate, -1: it falls (on a line
        through a row of features).
        """
        a = {"x": 0, "y": 1}[axis]
        p, c = self.pitch_um[a], self.origin_um[a]
        half = self.duty_cycle * p / 2
        k = np.arange(math.floor((lo_um - c) / p) - 1, math.ceil((hi_um - c) / p) + 2)
        enter, leave = c + k * p - half, c + k * p + half
        pos = np.concatenate([enter, leave])
        # Entering a pit the height falls; entering a pillar it rises.
        sign = 1.0 if self.kind == "pillars" else -1.0
        pol = np.concatenate([np.full(len(k), sign), np.full(len(k), -sign)])
        keep = (pos > lo_um) & (pos < hi_um)
        order = np.argsort(pos[keep])
        return pos[keep][order], pol[keep][order]


class Steps(Sample):
    """Terraces: h = step_height * floor((u - origin) / terrace_width), u = x or y.

    Parameters
    ----------
    step_height_um : float
        Height of each step [um] (negative: steps down).
    terrace_width_um : float
        Width of each terrace [um], > 0.
    axis : {'x', 'y'}
        The axis the steps climb along.
    origin_um : float
        Position of the step up to the terrace at height 0 [um].

    """

    def __init__(self, step_height_um: float = 0.05, terrace_width_um: float = 0.5, axis: str = "x",
                 origin_um: float = 0.0):
        self.step_height_um = _finite("step_height_um", step_height_um)
        self.terrace_width_um = _positive("terrace_width_um", terrace_width_um)
        if axis not in ("x", "y"):
            raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
        self.axis = axis
        self.origin_um = _finite("origin_um", origin_um)

    def _height(self, x, y):
        u = x if self.axis == "x" else y
        return self.step_height_um * np.floor((u - self.origin_um) / self.terrace_width_um)


class HeightMap(Sample):
    """A height map on a regular grid, interpolated bilinearly.

    Row j, column i of ``heights_um`` is the height at the pixel centre
    ``(x0 + (i + 1/2) dx, y0 + (j + 1/2) dy)``, dx = size_x / columns, dy = size_y / rows, with
    (x0, y0) = ``corner_um`` (the same convention as the raster's images and Gwyddion's fields,
    whose first row is the first scan line). Between centres the height is bilinear; beyond the
    outermost centres it is the nearest edge value (the map is extended, never NaN).

    Parameters
    ----------
    heights_um : array_like, shape (rows, columns)
        Finite heights [um], at least 2 x 2.
    size_um : (float, float)
        Physical size (x, y) of the map [um].
    corner_um : (float, float)
        Lower corner (x0, y0) [um].

    """

    def __init__(self, heights_um, size_um, corner_um=(0.0, 0.0)):
        h = np.asarray(heights_um, dtype=float)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"heights_um must be a 2-D array of at least 2 x 2, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("heights_um holds non-finite values")
        self.heights_um = h
        self.size_um = _pair("size_um", size_um)
        if min(self.size_um) <= 0:
            raise ValueError(f"size_um must be > 0, got {size_um!r}")
        self.corner_um = _pair("corner_um", corner_um)
        rows, cols = h.shape
        self.pixel_um = (self.size_um[0] / cols, self.size_um[1] / rows)

    @classmethod
    def from_file(cls, path, size_um=None, corner_um=None, channel: int | None = None) -> HeightMap:
        """Load ``.npy`` (heights in um; ``size_um`` required) or ``.gwy`` (size and offset from the file).

        A ``.gwy`` data field must have lateral and height units of metres; ``size_um`` and
        ``corner_um``, if given, replace the file's. ``channel`` picks a data field (default: the
        lowest numbered).
        """
        path = Path(path).expanduser()
        if not path.is_file():
            raise ValueError(f"height map {str(path)!r} does not exist")
        if path.suffix == ".npy":
            if size_um is None:
                raise ValueError(f"height map {str(path)!r}: a .npy holds no size; give size_um")
            return cls(np.load(path, allow_pickle=False), size_um, (0.0, 0.0) if corner_um is None else corner_um)
        if path.suffix == ".gwy":
            heights, size, corner = _read_gwy_field(path, channel)
            return cls(heights, size if size_um is None else size_um, corner if corner_um is None else corner_um)
        raise ValueError(f"height map {str(path)!r}: expected a .npy or .gwy file")

    def _height(self, x, y):
        rows, cols = self.heights_um.shape
        # Fractional index of the pixel centres, clamped: the edge value beyond them.
        fi = np.clip((x - self.corner_um[0]) / self.pixel_um[0] - 0.5, 0.0, cols - 1.0)
        fj = np.clip((y - self.corner_um[1]) / self.pixel_um[1] - 0.5, 0.0, rows - 1.0)
        i0 = np.minimum(np.floor(fi).astype(np.int64), cols - 2)
        j0 = np.minimum(np.floor(fj).astype(np.int64), rows - 2)
        ti, tj = fi - i0, fj - j0
        h = self.heights_um
        bottom = h[j0, i0] * (1 - ti) + h[j0, i0 + 1] * ti
        top = h[j0 + 1, i0] * (1 - ti) + h[j0 + 1, i0 + 1] * ti
        return bottom * (1 - tj) + top * tj


def _read_gwy_field(path: Path, channel: int | None):
    """(heights [um], size [um], corner [um]) of one data field of a Gwyddion file."""
    # Imported on use: only .gwy height maps need it (a pip package, pure Python).
    import gwyfile

    try:
        container = gwyfile.load(str(path))
    except (OSError, AssertionError, ValueError, KeyError) as exc:
        raise ValueError(f"height map {str(path)!r} is not a readable .gwy file ({exc!r})") from None
    channels = sorted(int(k.split("/")[1]) for k in container if k.endswith("/data") and k.count("/") == 2)
    if not channels:
        raise ValueError(f"height map {str(path)!r} holds no data field")
    ch = channels[0] if channel is None else int(channel)
    if ch not in channels:
        raise ValueError(f"height map {str(path)!r} has no channel {ch} (channels {channels})")
    field = container[f"/{ch}/data"]
    for key in ("si_unit_xy", "si_unit_z"):
        unit = field.get(key)
        unit = unit["unitstr"] if unit is not None else ""
        if unit != "m":
            raise ValueError(f"height map {str(path)!r}: {key} is {unit!r}, expected 'm'")
    size = (field["xreal"] * M_TO_UM, field["yreal"] * M_TO_UM)
    corner = (field.get("xoff", 0.0) * M_TO_UM, field.get("yoff", 0.0) * M_TO_UM)
    return np.asarray(field.data, dtype=float) * M_TO_UM, size, corner


_KINDS = {"grating": Grating, "steps": Steps, "file": HeightMap.from_file}


def make_sample(kind: str, **params) -> Sample:
    """A sample by name: 'grating', 'steps' or 'file' (``path`` and :meth:`HeightMap.from_file`'s arguments).

    An unknown kind or parameter raises ValueError naming it.
    """
    try:
        build = _KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown sample kind {kind!r}; choose one of {sorted(_KINDS)}") from None
    try:
        return build(**params)
    except TypeError as exc:
        raise ValueError(f"sample {kind!r}: {exc}") from None


class TopographyProbe:
    """The z signal of a stream of tip positions: h(x, y) -> z loop -> + z noise -> topography [um].

    The height is read where the tip really is (pass the true position, not the commanded or the
    measured one). An AFM's topography channel is its z actuator's command, which follows the
    surface through the z feedback loop: modelled as a first-order low-pass of bandwidth B
    (``z_bandwidth_hz``, 0 = ideal), w_c / (s + w_c) discretised with a zero-order hold. A step
    of the surface then reaches the image as an exponential of time constant 1 / (2 pi B): the
    streaks behind edges at high line rates. The z noise (white, ``z_noise_rms_um``) is added after
    the loop: it is the noise of the z sensor that reads the actuator, which the loop does not see.

    Cross-coupling between the axes moves the tip in the sample plane to
    (x + c_yx y, y + c_xy x): a tube's quadrant electrodes are never exactly square to the
    sample's axes, and its bending carries the tip a little along the other axis. Each axis's
    sensor measures its own axis only, so neither ``measured_position`` nor ``true_position``
    shows it; the image does (a grating's rows sheared, its pitch stretched). Default 0.

    The loop starts in the steady state of the first height it is given (it was engaged before
    the scan), so a stream without a jump at its start has no start-up transient. Both the loop's
    state and the noise generator carry across blocks: a stream of blocks equals one long array
    bit for bit.

    Parameters
    ----------
    sample : Sample
        What is scanned.
    z_noise_rms_um : float
        rms of the additive white noise [um], >= 0.
    z_bandwidth_hz : float
        -3 dB frequency of the z loop [Hz]; 0 disables it; below Nyquist.
    sample_rate_hz : float
        fs of the stream [Hz] (needed for the loop).
    seed : int or None
        Seed of the noise generator.
    coupling_x_to_y : float
        c_xy: the tip's y displacement per unit of x displacement, |c_xy| <= MAX_COUPLING.
    coupling_y_to_x : float
        c_yx: the tip's x displacement per unit of y displacement, |c_yx| <= MAX_COUPLING.

    """

    def __init__(self, sample: Sample, z_noise_rms_um: float = 0.0, z_bandwidth_hz: float = 0.0,
                 sample_rate_hz: float | None = None, seed: int | None = 0, coupling_x_to_y: float = 0.0,
                 coupling_y_to_x: float = 0.0):
        if not isinstance(sample, Sample):
            raise ValueError(f"sample must be a Sample, got {type(sample).__name__}")
        self.sample = sample
        self.z_noise_rms_um = _finite("z_noise_rms_um", z_noise_rms_um)
        if self.z_noise_rms_um < 0:
            raise ValueError(f"z_noise_rms_um must be >= 0, got {z_noise_rms_um!r}")
        self.z_bandwidth_hz = _finite("z_bandwidth_hz", z_bandwidth_hz)
        if self.z_bandwidth_hz < 0:
            raise ValueError(f"z_bandwidth_hz must be >= 0 (0 disables the z loop), got {z_bandwidth_hz!r}")
        self.coupling_x_to_y = _coupling("coupling_x_to_y", coupling_x_to_y)
        self.coupling_y_to_x = _coupling("coupling_y_to_x", coupling_y_to_x)
        self._loop = None
        if self.z_bandwidth_hz > 0:
            if sample_rate_hz is None:
                raise ValueError("sample_rate_hz must be given when z_bandwidth_hz > 0")
            fs = _positive("sample_rate_hz", sample_rate_hz)
            if self.z_bandwidth_hz >= fs / 2:
                raise ValueError(f"z_bandwidth_hz ({self.z_bandwidth_hz}) must be below Nyquist ({fs / 2})")
            # Imported here: scipy.signal costs probe_sim a second of start-up, and only the z loop needs it.
            from piezo_waveform.filters import BlockFilter

            from piezo_model.lti import zoh_sos

            w_c = 2 * math.pi * self.z_bandwidth_hz
            self._loop = BlockFilter(zoh_sos([], [-w_c], w_c, fs))   # unity DC gain
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        """Re-seed the noise; the loop re-engages on the next block's first height."""
        self._rng = np.random.default_rng(self.seed)
        self._engaged = False

    def process(self, x_um, y_um) -> np.ndarray:
        """True tip positions (1-D blocks, same length) [um] -> topography [um]."""
        x, y = np.asarray(x_um, dtype=float), np.asarray(y_um, dtype=float)
        if x.ndim != 1 or x.shape != y.shape:
            raise ValueError(f"x_um and y_um must be 1-D blocks of one length, got shapes {x.shape}, {y.shape}")
        if self.coupling_x_to_y or self.coupling_y_to_x:
            x, y = x + self.coupling_y_to_x * y, y + self.coupling_x_to_y * x
        z = self.sample.height_um(x, y)
        if self._loop is not None and len(z):
            if not self._engaged:
                self._loop.reset(z[0])
            z = self._loop.process(z)
        if len(z):
            self._engaged = True
        if self.z_noise_rms_um > 0:
            z = z + self.z_noise_rms_um * self._rng.standard_normal(z.size)
        return z
