"""In-process costs of the two hot cores: the feedforward's streaming inverse and the simulator."""

from __future__ import annotations

import time

import numpy as np
from piezo_bringup.graph import default_params_file
from piezo_feedforward.stream import FeedforwardStream
from piezo_model.builders.feedforward import feedforward_design_from_params
from piezo_model.builders.plant import plant_from_params
from piezo_model.parameters import resolve

__all__ = ["core_costs"]


def core_costs(repeats: int = 5) -> dict:
    """Feedforward for 1 s at 100 kS/s (optimal inverse, 1024 segments) and the simulator's cost per sample."""
    fs, block = 100_000.0, 1024
    base = default_params_file()
    files = [base, base.parent / "paper.yaml"]
    p = resolve("feedforward", "/piezo", files, overrides={"mode": "optimal_inverse", "model_file": "table1_voltage",
                                                            "sample_rate_hz": fs, "block_size": block})
    fir, model = feedforward_design_from_params(p)
    n = int(fs)
    y = 2.0 * np.sin(2 * np.pi * 10 * np.arange(n) / fs)
    ff_times = []
    for _ in range(repeats):
        st = FeedforwardStream(fir, block, 0, 630)
        t = time.perf_counter()
        for i in range(0, n, block):
            st.push(y[i:i + block])
        ff_times.append(time.perf_counter() - t)
    tube_params = resolve("tube_sim", "/piezo", files, overrides={"sample_rate_hz": fs, "hysteresis_enabled": True})
    drive = 20.0 * y / model.dc_gain()
    sim_times = []
    for _ in range(repeats):
        plant = plant_from_params(tube_params)
        plant.process("voltage", drive[:block])   # JIT warm-up
        t = time.perf_counter()
        for i in range(0, n, block):
            plant.process("voltage", drive[i:i + block])
        sim_times.append(time.perf_counter() - t)
    return {"feedforward_1s_at_100ksps_ms": 1e3 * min(ff_times), "feedforward_1s_median_ms": 1e3 * float(
        np.median(ff_times)), "feedforward_preview_samples": int(fir.preview_samples),
        "feedforward_taps": int(len(fir.taps)),
        "simulator_ns_per_sample": 1e9 * min(sim_times) / n,
        "simulator_ns_per_sample_median": 1e9 * float(np.median(sim_times)) / n}
