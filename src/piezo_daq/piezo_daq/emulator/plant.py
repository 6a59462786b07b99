"""What the emulated card is wired to: behind each AO channel our amplifier, tube and sensor (pure).

AO channel k -> amplifier k -> tube k -> sensor k -> AI channel k, in volts:
``AI = (position - sensor_offset_um) / sensor_gain_um_per_v``. Optionally one more AI channel reads
the height of a sample under the tip (:class:`HeightWiring`, an AFM's z signal): the
``probe_sim`` node's :class:`~piezo_model.sample.TopographyProbe` (built by
:mod:`piezo_model.builders.probe` from the same parameters) at the two tubes' *true* x, y positions
of the same tick, ``AI = (height - height_offset_um) / height_gain_um_per_v``. The amplifier and the tube are the
ones the simulator runs, built by ``piezo_model``'s builders from the ``amplifier`` and ``tube_sim``
parameter tables (:func:`channel_parameters` resolves them from ROS parameter files by ROS's rules),
so the same files give the same amplifier, truth model, hysteresis, sensor noise and seed as
``--hardware sim``.

Two differences from the simulator, both physical:

- the sensor is analog here; the card's ADC (16 bits over the AI range) quantises instead of the
  simulator's sensor ADC (``adc_bits`` over ``adc_full_scale_um``, not used). With the default
  scaling, 1 um/V over +-10 V, the two grids are the same and the numbers are identical;
- the models are discretised at the rate the card really runs, the requested rate coerced to its
  timebase (63000 Hz on a 100 MHz timebase is 63011.97 Hz), rebuilt when a generation starts at
  another rate.

Timing: the amplifier's ZOH discretisation has no direct feedthrough, so AI at tick n reflects AO up
to n - 1, the convention of the tick model and of ``tube_sim``. The height at tick n is read where
the tips are at tick n, as ``probe_sim`` reads it from ``true_position[n]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from piezo_model.builders.amplifier import amplifier_from_params
from piezo_model.builders.plant import plant_from_params
from piezo_model.builders.probe import probe_from_params, sample_from_params
from piezo_model.drives import charge_crossover_hz, drive_quantity
from piezo_model.parameters import resolve, validate_all

__all__ = ["ChannelPlant", "HeightWiring", "PlantBackend", "channel_parameters", "probe_parameters"]


def channel_parameters(params_files: Iterable = (), namespace: str = "/piezo", overrides: Mapping | None = None,
                       seed_offset: int = 0) -> tuple[dict, dict]:
    """``(amplifier, tube_sim)`` parameters of one channel, as those two nodes would get them.

    Parameters
    ----------
    params_files : iterable of path
        ROS 2 parameter files, in command-line order.
    namespace : str
        The axis' namespace (node-specific sections ``/ns/amplifier`` apply).
    overrides : mapping, optional
        ``{"amplifier": {...}, "tube_sim": {...}}`` applied last (what ``-p`` gives the CLI).
    seed_offset : int
        Added to the sensor seed (distinct noise per channel when several share one namespace).

    """
    overrides = overrides or {}
    files = list(params_files)
    amp = resolve("amplifier", namespace, files, overrides=overrides.get("amplifier"))
    tube = resolve("tube_sim", namespace, files, overrides=overrides.get("tube_sim"))
    tube["seed"] = int(tube["seed"]) + int(seed_offset)
    return amp, tube


def probe_parameters(params_files: Iterable = (), namespace: str = "/piezo_z",
                     overrides: Mapping | None = None) -> dict:
    """``probe_sim`` parameters as that node would get them in ``namespace`` (``overrides`` last), checked.

    Raises ValueError with every reason (a value out of range, a missing height map file ...).
    """
    values = resolve("probe_sim", namespace, list(params_files), overrides=overrides)
    reasons = validate_all("probe_sim", values)
    if reasons:
        raise ValueError("probe_sim: " + "; ".join(reasons))
    return values


@dataclasses.dataclass(frozen=True)
class HeightWiring:
    """The height channel: which AI channel, which tubes are x and y, the scaling, the sample and z signal.

    Attributes
    ----------
    ai : int
        AI channel index of the height.
    probe_params : dict
        ``probe_sim`` parameters (:func:`probe_parameters`): sample, z loop, z noise and its seed;
        ``sample_rate_hz`` is replaced by the card's rate.
    x_plant, y_plant : int
        The AO channels whose tubes move the tip in x and in y.
    gain_um_per_v, offset_um : float
        height = gain * AI volts + offset.

    """

    ai: int
    probe_params: dict
    x_plant: int = 0
    y_plant: int = 1
    gain_um_per_v: float = 1.0
    offset_um: float = 0.0


@dataclasses.dataclass
class ChannelPlant:
    """One AO channel's amplifier, tube and sensor, discretised at ``rate_hz``."""

    amplifier_params: dict
    tube_params: dict
    rate_hz: float

    def __post_init__(self):
        amp = dict(self.amplifier_params, sample_rate_hz=float(self.rate_hz))
        tube = dict(self.tube_params, sample_rate_hz=float(self.rate_hz), adc_bits=0)  # the card's ADC quantises
        crossover_hz = charge_crossover_hz(amp)
        if crossover_hz > 0:  # the tube's hysteresis follows the amplifier, as in the simulated graph
            tube["charge_crossover_hz"] = crossover_hz
        self.quantity = drive_quantity(amp["drive_mode"])
        self.amplifier = amplifier_from_params(amp)
        self.plant = plant_from_params(tube)
        self.last_position_um = 0.0
        self.last_true_um = 0.0

    def process(self, ao_volts: np.ndarray) -> np.ndarray:
        """AO volts of this channel -> sensor position [um], same ticks (reflects AO up to n - 1)."""
        return self.process_with_truth(ao_volts)[1]

    def process_with_truth(self, ao_volts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """AO volts of this channel -> (true position, sensor position) [um], same ticks."""
        drive, _ = self.amplifier.process(ao_volts)
        true, position, _ = self.plant.process_with_truth(self.quantity, drive)
        if len(position):
            self.last_position_um = float(position[-1])
            self.last_true_um = float(true[-1])
        return true, position


class PlantBackend:
    """A card's backend (:class:`piezo_daq.emulator.spec.Backend`): a :class:`ChannelPlant` per AO channel.

    Parameters
    ----------
    n_ao, n_ai : int
        The card's channel counts.
    channels : sequence of (dict, dict)
        ``(amplifier, tube_sim)`` parameters per AO channel (:func:`channel_parameters`); AO channels
        beyond the list drive nothing.
    sensor_gain_um_per_v, sensor_offset_um : float
        The sensor's scaling: position = gain * volts + offset.
    wiring : mapping, optional
        ``{ai index: ao index}``: which sensor each AI channel reads (default AI k <- sensor of AO k).
    rate_hz : float, optional
        Rate to build (and warm up: the hysteresis kernels compile on first use) the models at before
        the first generation; default the channels' ``sample_rate_hz``.
    height : HeightWiring, optional
        One more AI channel reading the sample's height at the tips' true x, y (none by default).

    """

    def __init__(self, n_ao: int, n_ai: int, channels: Sequence[tuple[dict, dict]], sensor_gain_um_per_v: float = 1.0,
                 sensor_offset_um: float = 0.0, wiring: Mapping[int, int] | None = None, rate_hz: float | None = None,
                 height: HeightWiring | None = None):
        if len(channels) > n_ao:
            raise ValueError(f"{len(channels)} channel plants for a card with {n_ao} AO channels")
        if not sensor_gain_um_per_v or not np.isfinite(sensor_gain_um_per_v):
            raise ValueError(f"sensor_gain_um_per_v must be finite and non-zero, got {sensor_gain_um_per_v}")
        self.n_ao, self.n_ai = int(n_ao), int(n_ai)
        self.channel_params = [(dict(a), dict(t)) for a, t in channels]
        self.gain = float(sensor_gain_um_per_v)
        self.offset = float(sensor_offset_um)
        self.wiring = dict(wiring) if wiring is not None else {i: i for i in range(min(len(channels), n_ai))}
        for ai, ao in self.wiring.items():
            if not (0 <= ai < self.n_ai and 0 <= ao < len(self.channel_params)):
                raise ValueError(f"wiring AI {ai} <- AO {ao}: no such channel or no plant on it")
        self.height = height
        self._sample = None
        if height is not None:
            if not 0 <= height.ai < self.n_ai or height.ai in self.wiring:
                raise ValueError(f"height on AI {height.ai}: no such channel, or a sensor is wired to it")
            for name, k in (("x", height.x_plant), ("y", height.y_plant)):
                if not 0 <= k < len(self.channel_params):
                    raise ValueError(f"the height's {name} tube is AO {k}, which has no plant (the height needs "
                                     f"two axes: {len(self.channel_params)} plant(s))")
            if not height.gain_um_per_v or not np.isfinite(height.gain_um_per_v):
                raise ValueError(f"height gain_um_per_v must be finite and non-zero, got {height.gain_um_per_v}")
            self._sample = sample_from_params(height.probe_params)  # a height map file is read once
        rate = rate_hz if rate_hz is not None else (channels[0][0]["sample_rate_hz"] if channels else 1.0)
        self._build(float(rate))
        for plant in self.plants:  # compile the kernels now, not inside the first timed call
            ChannelPlant(plant.amplifier_params, plant.tube_params, plant.rate_hz).process(np.zeros(16))

    def _build(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.plants = [ChannelPlant(a, t, rate_hz) for a, t in self.channel_params]
        # The z loop is discretised at the card's rate, and its noise re-seeded, with the tubes.
        self.probe = None if self.height is None else probe_from_params(
            dict(self.height.probe_params, sample_rate_hz=float(rate_hz)), self._sample)
        self.last_height_um = 0.0

    def start(self, rate_hz: float) -> None:
        """A generation starts: rebuild (fresh state) only if it runs at another rate than the models."""
        if abs(rate_hz - self.rate_hz) > 1e-9 * rate_hz:
            self._build(float(rate_hz))

    def reset(self) -> None:
        """Fresh models (at rest, noise re-seeded), as a newly started simulator."""
        self._build(self.rate_hz)

    def _volts(self, position_um: np.ndarray) -> np.ndarray:
        return (position_um - self.offset) / self.gain

    def process(self, ao_volts: np.ndarray) -> np.ndarray:
        n = ao_volts.shape[1]
        both = [plant.process_with_truth(ao_volts[k]) for k, plant in enumerate(self.plants)]
        out = np.zeros((self.n_ai, n))
        for ai, ao in self.wiring.items():
            out[ai] = self._volts(both[ao][1])
        if self.probe is not None:
            h = self.height
            height_um = self.probe.process(both[h.x_plant][0], both[h.y_plant][0])
            if n:
                self.last_height_um = float(height_um[-1])
            out[h.ai] = (height_um - h.offset_um) / h.gain_um_per_v
        return out

    def observe(self, held_ao: np.ndarray, n: int) -> np.ndarray:
        """AI while no generation runs: each sensor's last reading, held (the models are not stepped)."""
        out = np.zeros((self.n_ai, n))
        for ai, ao in self.wiring.items():
            out[ai] = self._volts(np.float64(self.plants[ao].last_position_um))
        if self.probe is not None:
            out[self.height.ai] = (self.last_height_um - self.height.offset_um) / self.height.gain_um_per_v
        return out
