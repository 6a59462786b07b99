"""The graph's signal chain without ROS: the same cores, the same blocks, the same numbers.

trajectory -> FeedforwardStream -> amplifier model -> TubeActuator -> InductiveSensor,
block by block exactly as the nodes process them, so a run here equals a run through the
graph bit for bit (a graph test checks it). Used for calibration and for quick studies;
every published number still comes from the graph (:mod:`piezo_bringup.runner`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml
from piezo_charge_amp.amplifiers import AmplifierLimits, make_amplifier
from piezo_feedforward.lti_model import load_model
from piezo_feedforward.stream import FeedforwardStream, design
from piezo_feedforward.trajectories import make_trajectory
from piezo_plant_sim.sensor import InductiveSensor
from piezo_plant_sim.tube import TubeActuator, default_hysteresis_config

from piezo_bringup.graph import MODEL_FOR_DRIVE
from piezo_bringup.tracking import crossing_fit_half_width, tracking_stats

__all__ = ["ChainParams", "simulate", "tracking_error"]


@dataclasses.dataclass
class ChainParams:
    """The parameters of every node that shape the signal (names as the nodes declare them)."""

    drive_mode: str = "voltage"
    mode: str = "dc_gain"
    error_weight_q: float = 1.0
    input_weight_r: float = 0.0
    r_corner_hz: float = 0.0
    r_order: int = 2
    preview_samples: int = -1
    tail_samples: int = -1
    crossfade_samples: int = 630
    sample_rate_hz: float = 63000.0
    block_size: int = 1024
    output_voltage_limit: float = 300.0
    output_current_limit: float = 0.1
    load_capacitance_f: float = 15e-9
    load_resistance_ohm: float = 10.0e6
    time_constant_mismatch: float = 0.0
    truth_model: str = ""
    truth_resonance_shift: float = 0.0
    truth_damping_scale: float = 1.0
    truth_gain_error: float = 0.0
    hysteresis_enabled: bool = True
    hysteresis_file: str = ""
    sensor_noise_rms: float = 0.02
    sensor_bandwidth_hz: float = 0.0
    adc_bits: int = 16
    adc_full_scale_um: float = 10.0
    seed: int = 1

    @classmethod
    def from_params_files(cls, paths, **overrides) -> ChainParams:
        """Read the node parameters from ROS 2 parameter files (wildcard and node sections)."""
        values: dict = {}
        names = {f.name for f in dataclasses.fields(cls)}
        for path in paths:
            data = yaml.safe_load(Path(path).read_text()) or {}
            for section in data.values():
                for key, value in (section or {}).get("ros__parameters", {}).items():
                    if key in names:
                        values[key] = value
        values.update(overrides)
        return cls(**values)


def simulate(params: ChainParams, trajectory, n_samples: int) -> dict:
    """Run the chain for ``n_samples`` of ``trajectory``; return the four streams (NaN-free).

    Outputs cover the samples the feedforward has emitted (its preview keeps the last
    ones in flight, as in the graph).
    """
    p = dataclasses.asdict(params)
    fs, block = params.sample_rate_hz, params.block_size
    model_name = MODEL_FOR_DRIVE[params.drive_mode]
    fir, _ = design({**p, "model_file": model_name})
    ff = FeedforwardStream(fir, block, 0, params.crossfade_samples)
    limits = AmplifierLimits(output_voltage_limit_v=params.output_voltage_limit,
                             output_current_limit_a=params.output_current_limit,
                             load_capacitance_f=params.load_capacitance_f)
    extra = {}
    if params.drive_mode != "voltage":
        extra["load_resistance_ohm"] = params.load_resistance_ohm
    if params.drive_mode == "charge_dc_accurate":
        extra["time_constant_mismatch"] = params.time_constant_mismatch
    amp = make_amplifier(params.drive_mode, load_model(model_name), fs, limits, **extra)
    quantity = "voltage" if params.drive_mode == "voltage" else "charge"
    truth = load_model(params.truth_model or {"voltage": "table1_voltage", "charge": "table2_charge"}[quantity])
    truth = truth.perturbed(resonance_shift=params.truth_resonance_shift, damping_scale=params.truth_damping_scale,
                            gain_error=params.truth_gain_error)
    hyst = (yaml.safe_load(Path(params.hysteresis_file).read_text()) if params.hysteresis_file
            else default_hysteresis_config())
    tube = TubeActuator(truth, fs, hysteresis_enabled=params.hysteresis_enabled, hysteresis_config=hyst)
    sensor = InductiveSensor(noise_rms_um=params.sensor_noise_rms, bandwidth_hz=params.sensor_bandwidth_hz,
                             adc_bits=params.adc_bits, adc_full_scale_um=params.adc_full_scale_um, seed=params.seed,
                             sample_rate_hz=fs)
    desired, u_all, drive_all, measured = [], [], [], []
    for n0 in range(0, n_samples, block):
        y_d = trajectory.samples(n0, min(block, n_samples - n0))
        desired.append(y_d)
        _, u = ff.push(y_d)
        if len(u) == 0:
            continue
        d, _ = amp.process(u)
        y = sensor.process(tube.process(d))
        u_all.append(u)
        drive_all.append(d)
        measured.append(y)
    cat = np.concatenate
    return {"desired_position": cat(desired), "amplifier_input": cat(u_all), "drive": cat(drive_all),
            "measured_position": cat(measured)}


def tracking_error(params: ChainParams, frequency_hz: float, periods: int | None = None, settle_s: float = 0.3,
                   range_um: float = 4.0, measure_s: float = 1.0) -> dict:
    """rms/max error and hysteresis width of the filtered ±2 um triangle, as the experiments measure them.

    Same periods as :class:`piezo_bringup.runner.RunConfig`: ``max(2, ceil(settle_s f))``
    discarded, then ``periods`` (default the whole periods in ``measure_s``, at least 3).
    """
    if not periods:
        periods = max(3, int(measure_s * frequency_hz))
    fs = params.sample_rate_hz
    period = int(round(fs / frequency_hz))
    discard = max(2, int(np.ceil(settle_s * frequency_hz)))
    traj = make_trajectory("triangle", frequency_hz=frequency_hz, sample_rate_hz=fs)
    n = (discard + periods) * period
    fir_preview = design({**dataclasses.asdict(params), "model_file": MODEL_FOR_DRIVE[params.drive_mode]})[0]
    total = n + fir_preview.preview_samples + 2 * params.block_size
    s = simulate(params, traj, total)
    start, stop = discard * period, n
    yd, y = s["desired_position"][start:stop], s["measured_position"][start:stop]
    stats = tracking_stats(yd, y, period, range_um, first_sample=start, phase_origin_sample=start,
                           fit_half_width=crossing_fit_half_width(period))
    return {"rms_error_percent": float(stats.rms_error_percent), "max_error_percent": float(stats.max_error_percent),
            "hysteresis_width_percent": float(stats.hysteresis_width_percent),
            "peak_input_v": float(np.max(np.abs(s["amplifier_input"][start:stop])))}
