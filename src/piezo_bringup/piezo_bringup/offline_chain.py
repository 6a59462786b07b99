"""The graph's signal chain without ROS: the same cores, the same blocks, the same numbers.

generator -> FeedforwardCore -> AmplifierCore -> TubeSimCore, block by block exactly as the nodes
process them (batch mode), each node's parameters resolved from the same parameter files by ROS's
rules (:func:`piezo_model.parameters.resolve`), so a run here equals a run through the graph bit for
bit (a graph test checks it). Used for calibration and for quick studies; every published number
still comes from the graph.
"""

from __future__ import annotations

import numpy as np
from piezo_charge_amp.core import AmplifierCore
from piezo_feedforward.feedforward import FeedforwardCore
from piezo_feedforward.generator import GeneratorCore
from piezo_model.parameters import resolve
from piezo_plant_sim.core import TubeSimCore

from piezo_bringup.graph import DEFAULT_NAMESPACE, positioning_graph

__all__ = ["node_parameters", "simulate"]

CHAIN = ("trajectory_generator", "feedforward", "amplifier", "tube_sim")


def node_parameters(params_files, drive_mode: str = "voltage", feedforward_mode: str = "dc_gain",
                    overrides: dict | None = None, namespace: str = DEFAULT_NAMESPACE) -> dict:
    """``{node: parameters}`` of the chain as the graph gives them (files, the graph's own values, overrides)."""
    params_files = list(params_files)
    specs = {s.name: s for s in positioning_graph(drive_mode, feedforward_mode, overrides, params_files=params_files,
                                                  namespace=namespace)}
    return {name: resolve(name, namespace, params_files, overrides=specs[name].parameters) for name in CHAIN}


def simulate(params: dict, n_samples: int) -> dict:
    """Run the chain for ``n_samples`` of desired position; return the four streams.

    ``params`` is :func:`node_parameters`' result. Outputs cover the samples the feedforward has
    emitted (its preview keeps the last ones in flight, as in the graph).
    """
    gen = GeneratorCore(params["trajectory_generator"], params["trajectory_generator"]["start_sample"])
    ff = FeedforwardCore(params["feedforward"])
    amp = AmplifierCore(params["amplifier"])
    ff.set_drive_limits(amp.drive_limits)
    info = gen.describe()
    ff.set_trajectory(info.period_samples, info.first_sample)
    tube = TubeSimCore(params["tube_sim"])
    fs = gen.fs
    desired, u_all, drive_all, measured = [], [], [], []
    while gen.next_sample - gen.first_sample < n_samples:
        block = gen.next_block()
        if block is None:
            break
        first, y_d = block
        desired.append(y_d)
        outs, _ = ff.push_desired(first, y_d, fs)
        for f0, u in outs:
            out = amp.process(f0, u, fs)
            if out is None:
                continue
            d_first, d = out
            accepted = tube.accept(d_first, d, fs, amp.output_quantity, amp.output_unit)
            u_all.append(u)
            drive_all.append(d)
            measured.append(tube.simulate(accepted.samples))
    cat = np.concatenate
    return {"desired_position": cat(desired)[:n_samples], "amplifier_input": cat(u_all), "drive": cat(drive_all),
            "measured_position": cat(measured)}
