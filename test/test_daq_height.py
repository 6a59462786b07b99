"""The height through daq_driver and the emulator: a known sample, a known path, a known height at every index.

The emulator (``daq_emulator``, its own process) has two tubes behind AO 0 (x) and AO 1 (y) and reads a
grating's height at their true positions on AI 2 (``--height-channel``, the ``probe_sim`` parameters as
``-p probe_sim.*``); the driver (started as ``ros2 run piezo_daq daq_driver``) reads AI 0, AI 1 and AI 2 in
one task and publishes ``/piezo_x/measured_position``, ``/piezo_y/measured_position`` and
``/piezo_z/topography``, the topic ``probe_sim`` publishes in simulation. The test talks to both only over
topics and the driver's lifecycle services. Without sensor noise the measured positions are the true ones
to the card's ADC step, so the height at index n must be the sample's height at (x[n], y[n]) of the same
n: one sample off on either axis, and the edges (a few nanometres of travel per sample here) disagree.
The grating's pits sit on a square lattice, the same along x and y, so it cannot tell x from y: the
terraces (steps along x only) do.
"""

from __future__ import annotations

import numpy as np
import pytest
from daq_helpers import (
    ACTIVATE,
    BLOCK,
    CONFIGURE,
    DEACTIVATE,
    FS,
    Feeder,
    collect,
    counter,
    driver,
    emulator,
    wait_state,
)
from graph_helpers import stop_process
from piezo_model.sample import Grating, Steps
from piezo_waveform.ros_glue import samples_of

from piezo_msgs.msg import Waveform

FQN = "/piezo/daq_driver"
LSB_V = 20.0 / 65536            # the card's AI step over +-10 V
SENSOR_UM_PER_V = 1.0           # the default sensor scaling: one ADC step is 0.31 nm
HEIGHT_UM_PER_V = 0.05          # 100 nm deep pits are -2 V on the height channel
PITCH_UM, DEPTH_NM = 0.5, 100.0
N_BLOCKS = 70                   # 1.1 s of input
#: The probe_sim parameters of each sample, and the sample they make (piezo_model.builders.probe's rules).
SAMPLES = {
    "grating": ({"sample": "grating", "pitch_um": PITCH_UM, "duty_cycle": 0.5, "depth_nm": DEPTH_NM, "feature": "pits"},
                Grating(pitch_um=PITCH_UM, duty_cycle=0.5, depth_um=DEPTH_NM * 1e-3)),
    "steps": ({"sample": "steps", "pitch_um": PITCH_UM, "depth_nm": DEPTH_NM},
              Steps(step_height_um=DEPTH_NM * 1e-3, terrace_width_um=PITCH_UM, axis="x")),
}


def x_volts(n):
    return 3.0 * np.sin(2 * np.pi * 50.0 * n / FS)   # the tube: about +-0.9 um, 50 Hz


def y_volts(n):
    return -2.0 + 4.0e-5 * n                          # a slow ramp: y crosses rows of pits


def by_index(blocks) -> dict[int, float]:
    firsts = [int(b.first_sample) for b in blocks]
    assert len(set(firsts)) == len(firsts), f"a block came twice: {sorted(firsts)}"
    return {int(b.first_sample) + i: v for b in blocks for i, v in enumerate(samples_of(b))}


def edges(sample, axis: str, u_um: np.ndarray) -> np.ndarray:
    """Where the sample's height jumps along ``axis``, over the path's range [um]."""
    lo, hi = float(u_um.min()) - 1.0, float(u_um.max()) + 1.0
    if isinstance(sample, Grating):
        return sample.edges_um(axis, lo, hi)[0]
    if axis != sample.axis:
        return np.zeros(0)
    k = np.arange(np.floor(lo / sample.terrace_width_um), np.ceil(hi / sample.terrace_width_um) + 1)
    return sample.origin_um + k * sample.terrace_width_um


def near_an_edge(sample, u_um: np.ndarray, axis: str) -> np.ndarray:
    """Within one ADC step of an edge: the measured position may lie on the other side of it."""
    e = edges(sample, axis, u_um)
    if not len(e):
        return np.zeros(len(u_um), dtype=bool)
    return np.min(np.abs(u_um[:, None] - e[None, :]), axis=1) <= SENSOR_UM_PER_V * LSB_V


def crossings(sample, u_um: np.ndarray, axis: str) -> int:
    """How often the path crosses one of the sample's edges along ``axis``."""
    return int(sum(np.count_nonzero(np.diff(np.sign(u_um - e))) for e in edges(sample, axis, u_um)))


def stream(test_node, tmp_path, params: dict, emulated_um_per_v: float, driver_um_per_v: float, until=None):
    """Both axes' path through driver + emulator reading the sample ``params`` describes; (diags, x, y, height).

    Returns the first ``N_BLOCKS`` blocks' samples of each stream by index, checked to be there, at the same
    indices block for block, and the height's quantity and unit. ``until(diags, height_blocks)``: also wait
    for this.
    """
    diags = collect(test_node)[0]
    got = {ns: test_node.collect(Waveform, f"{ns}/measured_position") for ns in ("/piezo_x", "/piezo_y")}
    height = test_node.collect(Waveform, "/piezo_z/topography")
    emu_args = ["--axes", "/piezo_x,/piezo_y", "--clock", "paced", "--height-channel", "ai2",
                "--height-gain-um-per-v", repr(emulated_um_per_v), "-p", "tube_sim.sensor_noise_rms:=0.0"]
    for k, v in params.items():
        emu_args += ["-p", f"probe_sim.{k}:={v}"]
    end = N_BLOCKS * BLOCK

    def all_there():
        return all(sum(len(b.samples) for b in blocks if b.first_sample < end) >= end
                   for blocks in (*got.values(), height)) and (until is None or until(diags, height))

    with emulator(*emu_args, log_path=tmp_path / "emu.log") as emu, \
            driver(emu.address, "axes:=[/piezo_x, /piezo_y]", "ao_channel:=ao0:1", "ai_channel:=ai0:1",
                   "height_channel:=ai2", f"height_gain_um_per_v:={driver_um_per_v!r}", "realtime:=false",
                   log_path=tmp_path / "drv.log") as proc:
        Feeder(test_node, "/piezo_x/amplifier_input", x_volts, n_blocks=N_BLOCKS)
        Feeder(test_node, "/piezo_y/amplifier_input", y_volts, n_blocks=N_BLOCKS)
        lc = test_node.lifecycle()
        # A transition slower than the client's 2 s resend (a loaded machine) answers its resend with a
        # refusal ("not available in state inactive"): the state says whether the first one took.
        assert lc.transition(FQN, CONFIGURE, 60.0) or wait_state(test_node, FQN, "inactive", 30.0)
        assert lc.transition(FQN, ACTIVATE, 20.0) or wait_state(test_node, FQN, "active", 30.0)
        assert test_node.spin_until(lambda: all_there() or proc.poll() is not None, 60.0)
        assert all_there(), {k: len(v) for k, v in got.items()} | {"height": len(height)}
        assert lc.transition(FQN, DEACTIVATE, 10.0)
        assert proc.poll() is None
    assert stop_process(proc) == 0
    assert all((b.quantity, b.unit, b.sample_rate) == ("height", "um", FS) for b in height)
    # The same indices, block for block: a reader pairs topography[n] with measured_position[n] as from probe_sim.
    firsts = [sorted(int(b.first_sample) for b in blocks if b.first_sample < end) for blocks in (*got.values(), height)]
    assert firsts[0] == firsts[1] == firsts[2] == [k * BLOCK for k in range(N_BLOCKS)]
    n = np.arange(end)
    x, y, z = by_index(got["/piezo_x"]), by_index(got["/piezo_y"]), by_index(height)
    return (diags, *(np.array([d[i] for i in n]) for d in (x, y, z)))


@pytest.mark.parametrize("kind", list(SAMPLES))
def test_the_height_channel_gives_the_samples_height_at_both_measured_axes_of_the_same_index(test_node, tmp_path,
                                                                                               kind):
    params, sample = SAMPLES[kind]
    diags, mx, my, h = stream(test_node, tmp_path, params, HEIGHT_UM_PER_V, HEIGHT_UM_PER_V)
    want = sample.height_um(mx, my)
    clear = ~(near_an_edge(sample, mx, "x") | near_an_edge(sample, my, "y"))
    # Known height at known indices: every clear sample is on its level (a pit floor, the top surface, a
    # terrace), to the height channel's ADC step.
    err = np.abs(h - want)
    assert np.max(err[clear]) <= HEIGHT_UM_PER_V * LSB_V, np.nonzero(clear & (err > HEIGHT_UM_PER_V * LSB_V))[0][:10]
    levels, counts = np.unique(want[clear], return_counts=True)
    assert len(levels) >= (2 if kind == "grating" else 4) and np.min(counts) > 1000, (levels, counts)
    # The path crossed many edges: a height labelled one sample off would be seen.
    assert crossings(sample, mx, "x") > 100
    if kind == "grating":
        assert crossings(sample, my, "y") >= 2
    for shift in (-1, 1):
        wrong = sample.height_um(np.roll(mx, shift), np.roll(my, shift))
        assert np.count_nonzero(np.abs(h - wrong)[clear][1:-1] > HEIGHT_UM_PER_V * LSB_V) > 50
    assert counter(diags, "height_out_of_range") == 0 and counter(diags, "height_nonfinite") == 0


def test_a_height_beyond_the_channels_range_is_limited_and_reported_on_diagnostics(test_node, tmp_path):
    """The pits read -20 V on a +-10 V channel: the card's ADC sits at its rail, the driver says so, once a sample."""
    params, sample = SAMPLES["grating"]
    gain = DEPTH_NM * 1e-3 / 20.0  # the pit floor at -20 V
    end = N_BLOCKS * BLOCK

    def railed(blocks) -> int:
        return sum(int(np.count_nonzero(samples_of(b) == -10.0 * gain)) for b in blocks if b.first_sample < end)

    # The driver reports a read's railed samples after publishing its blocks: wait for the report of them all.
    diags, mx, my, h = stream(test_node, tmp_path, params, gain, gain,
                              until=lambda d, blocks: counter(d, "height_out_of_range") >= railed(blocks) > 0)
    want = sample.height_um(mx, my)
    clear = ~(near_an_edge(sample, mx, "x") | near_an_edge(sample, my, "y"))
    floor = clear & (want < 0)
    assert np.count_nonzero(floor) > 5000
    assert np.all(h[floor] == -10.0 * gain)  # limited to the range: -0.05 um, never the 0.1 um pit
    assert np.all(np.abs(h[clear & (want == 0)]) <= gain * LSB_V)
    assert counter(diags, "height_out_of_range") >= np.count_nonzero(h == -10.0 * gain) >= np.count_nonzero(floor)
    assert counter(diags, "height_nonfinite") == 0
