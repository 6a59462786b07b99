"""What the emulated card is wired to: behind each AO channel our amplifier, tube and sensor (pure).

AO channel k -> amplifier k -> tube k -> sensor k -> AI channel k, in volts:
``AI = (position - sensor_offset_um) / sensor_gain_um_per_v``. The amplifier and the tube are the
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
to n - 1, the convention of the tick model and of ``tube_sim``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from piezo_model.builders.amplifier import amplifier_from_params
from piezo_model.builders.plant import plant_from_params
from piezo_model.drives import charge_crossover_hz, drive_quantity
from piezo_model.parameters import resolve

__all__ = ["ChannelPlant", "PlantBackend", "channel_parameters"]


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

    def process(self, ao_volts: np.ndarray) -> np.ndarray:
        """AO volts of this channel -> sensor position [um], same ticks (reflects AO up to n - 1)."""
        drive, _ = self.amplifier.process(ao_volts)
        position, _ = self.plant.process(self.quantity, drive)
        if len(position):
            self.last_position_um = float(position[-1])
        return position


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

    """

    def __init__(self, n_ao: int, n_ai: int, channels: Sequence[tuple[dict, dict]], sensor_gain_um_per_v: float = 1.0,
                 sensor_offset_um: float = 0.0, wiring: Mapping[int, int] | None = None, rate_hz: float | None = None):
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
        rate = rate_hz if rate_hz is not None else (channels[0][0]["sample_rate_hz"] if channels else 1.0)
        self._build(float(rate))
        for plant in self.plants:  # compile the kernels now, not inside the first timed call
            ChannelPlant(plant.amplifier_params, plant.tube_params, plant.rate_hz).process(np.zeros(16))

    def _build(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.plants = [ChannelPlant(a, t, rate_hz) for a, t in self.channel_params]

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
        positions = [plant.process(ao_volts[k]) for k, plant in enumerate(self.plants)]
        out = np.zeros((self.n_ai, n))
        for ai, ao in self.wiring.items():
            out[ai] = self._volts(positions[ao])
        return out

    def observe(self, held_ao: np.ndarray, n: int) -> np.ndarray:
        """AI while no generation runs: each sensor's last reading, held (the models are not stepped)."""
        out = np.zeros((self.n_ai, n))
        for ai, ao in self.wiring.items():
            out[ai] = self._volts(np.float64(self.plants[ao].last_position_um))
        return out
