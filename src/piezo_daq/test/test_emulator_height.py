"""The emulator's height channel: the probe_sim sample read at the two tubes' true positions of the same tick."""

from __future__ import annotations

import numpy as np
import pytest
from piezo_daq.emulator.cli import ai_index, build_emulator
from piezo_daq.emulator.plant import HeightWiring, PlantBackend
from piezo_model.builders.amplifier import amplifier_from_params
from piezo_model.builders.plant import plant_from_params
from piezo_model.parameters import defaults
from piezo_model.sample import Grating, Steps, TopographyProbe

FS = 63000.0


def plant_params(**tube):
    amp, t = defaults("amplifier"), defaults("tube_sim")
    t.update(tube)
    return amp, t


def probe_params(**kw):
    p = defaults("probe_sim")
    p.update(kw)
    return p


def drive(n=6000):
    k = np.arange(n)
    return np.vstack([3.0 * np.sin(2 * np.pi * 40 * k / FS), 2.0 * np.sin(2 * np.pi * 7 * k / FS + 0.3)])


def test_the_height_is_the_probe_sims_sample_at_the_true_positions_of_the_same_tick():
    """Sensor noise on: the height follows the true positions (before the sensor), tick for tick."""
    amp, tube = plant_params(sensor_noise_rms=0.03, seed=4)
    probe = probe_params(sample="grating", pitch_um=0.5, depth_nm=80.0, z_noise_rms_nm=0.5, z_loop_bandwidth_hz=2000.0,
                         seed=9)
    wiring = HeightWiring(ai=2, probe_params=probe, gain_um_per_v=0.2, offset_um=0.05)
    backend = PlantBackend(2, 16, [(amp, tube), (amp, dict(tube, seed=5))], rate_hz=FS, height=wiring)
    u = drive()
    ai = np.concatenate([backend.process(u[:, i:i + 777]) for i in range(0, u.shape[1], 777)], axis=1)
    # The same chain built here from the model's pieces: amplifier -> tube (true) -> sensor (measured).
    true, measured = [], []
    for k, seed in enumerate((4, 5)):
        a = amplifier_from_params(dict(amp, sample_rate_hz=FS))
        p = plant_from_params(dict(tube, seed=seed, sample_rate_hz=FS, adc_bits=0))
        x = p.tubes["voltage"].process(a.process(u[k])[0])
        true.append(x)
        measured.append(p.sensor.process(x))
    np.testing.assert_array_equal(ai[0], measured[0])
    np.testing.assert_array_equal(ai[1], measured[1])
    z = TopographyProbe(Grating(pitch_um=0.5, depth_um=0.08), z_noise_rms_um=0.5e-3, z_bandwidth_hz=2000.0,
                        sample_rate_hz=FS, seed=9).process(true[0], true[1])
    np.testing.assert_allclose(0.2 * ai[2] + 0.05, z, rtol=0, atol=1e-15)
    assert np.all(ai[3:] == 0.0)
    # read at the measured positions instead, the edges move: the sensor's noise reaches the image
    at_measured = TopographyProbe(Grating(pitch_um=0.5, depth_um=0.08), z_noise_rms_um=0.5e-3, z_bandwidth_hz=2000.0,
                                  sample_rate_hz=FS, seed=9).process(measured[0], measured[1])
    assert np.max(np.abs(at_measured - z)) > 0.01
    # no generation: the last height is held, the models are not stepped
    assert np.all(backend.observe(np.zeros(2), 5)[2] == ai[2, -1])


def test_x_is_the_first_tube_and_y_the_second():
    amp, tube = plant_params(sensor_noise_rms=0.0)
    wiring = HeightWiring(ai=4, probe_params=probe_params(sample="steps", pitch_um=0.25, depth_nm=10.0))
    u = drive(3000)
    only_y = PlantBackend(2, 16, [(amp, tube), (amp, tube)], rate_hz=FS, height=wiring).process(
        np.vstack([np.zeros(3000), u[1]]))
    only_x = PlantBackend(2, 16, [(amp, tube), (amp, tube)], rate_hz=FS, height=wiring).process(
        np.vstack([u[0], np.zeros(3000)]))
    assert np.all(only_y[4] == only_y[4, 0])  # the steps climb along x: y alone never changes the height
    np.testing.assert_array_equal(only_x[4], Steps(0.01, 0.25).height_um(only_x[0], 0.0))
    assert len(np.unique(only_x[4])) > 5


def test_the_cross_coupling_of_the_probe_sim_parameters_reaches_the_height_as_in_probe_sim():
    amp, tube = plant_params(sensor_noise_rms=0.0)
    coupled = probe_params(coupling_x_to_y=0.05, coupling_y_to_x=-0.02)
    u = drive(3000)
    ai = PlantBackend(2, 16, [(amp, tube), (amp, tube)], rate_hz=FS,
                      height=HeightWiring(ai=2, probe_params=coupled)).process(u)
    plain = PlantBackend(2, 16, [(amp, tube), (amp, tube)], rate_hz=FS,
                         height=HeightWiring(ai=2, probe_params=probe_params())).process(u)
    # The sensors do not see it (they measure each tube along its own axis); the height does.
    np.testing.assert_array_equal(ai[:2], plain[:2])
    np.testing.assert_array_equal(ai[2], Grating().height_um(ai[0] - 0.02 * ai[1], ai[1] + 0.05 * ai[0]))
    assert np.count_nonzero(ai[2] != plain[2]) > 10


def test_the_z_loop_is_discretised_at_the_rate_the_card_runs():
    amp, tube = plant_params()
    wiring = HeightWiring(ai=2, probe_params=probe_params(sample="steps", pitch_um=1.0, depth_nm=100.0,
                                                          z_loop_bandwidth_hz=1000.0))
    backend = PlantBackend(2, 16, [(amp, tube), (amp, tube)], rate_hz=FS, height=wiring)
    first = backend.probe
    backend.start(FS)
    assert backend.probe is first  # same rate: the loop's state lives on
    backend.start(62500.0)
    assert backend.probe is not first
    # A step of the surface (x from terrace 0 to terrace 1): the first-order loop, ZOH at the card's rate,
    # answers one sample late with 1 - exp(-2 pi B / fs) of the step.
    z = backend.probe.process(np.array([0.5, 1.5, 1.5, 1.5]), np.zeros(4))
    decay = np.exp(-2 * np.pi * 1000.0 / 62500.0)
    np.testing.assert_allclose(z, 0.1 * np.array([0.0, 0.0, 1 - decay, 1 - decay ** 2]), rtol=1e-12, atol=1e-17)


def test_the_cli_resolves_the_sample_as_probe_sim_would_and_refuses_what_cannot_work(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**/probe_sim:\n  ros__parameters:\n    sample: steps\n    pitch_um: 0.75\n"
                 "/piezo_z/probe_sim:\n  ros__parameters:\n    depth_nm: 40.0\n"
                 "/piezo_q/probe_sim:\n  ros__parameters:\n    depth_nm: 7.0\n")
    emu = build_emulator([str(f)], axes=["/piezo_x", "/piezo_y"], height_channel="Dev1/ai3",
                         overrides={"probe_sim": {"seed": 11}}, height_gain_um_per_v=0.1)
    backend = emu.model.device("Dev1").backend
    h = backend.height
    assert (h.ai, h.x_plant, h.y_plant, h.gain_um_per_v) == (3, 0, 1, 0.1)
    p = h.probe_params
    assert (p["sample"], p["pitch_um"], p["depth_nm"], p["seed"]) == ("steps", 0.75, 40.0, 11)
    assert isinstance(backend.probe.sample, Steps) and backend.probe.sample.terrace_width_um == 0.75
    assert build_emulator([str(f)], height_channel="ai2", height_namespace="/piezo_q").model.device(
        "Dev1").backend.height.probe_params["depth_nm"] == 7.0
    assert build_emulator().model.device("Dev1").backend.height is None
    assert (ai_index("ai2", "Dev1"), ai_index("/dev1/AI12", "Dev1")) == (2, 12)
    for kw, reason in ((dict(height_channel="ao2"), "expected an AI channel"),
                       (dict(height_channel="ai0"), "a sensor is wired to it"),
                       (dict(height_channel="ai2", backend="loopback"), "needs the plant backend"),
                       (dict(height_channel="ai2", axes=["/piezo_x"]), "needs two axes"),
                       (dict(height_channel="ai2", overrides={"probe_sim": {"pitch_um": -1.0}}), "probe_sim: "),
                       (dict(height_channel="ai2", overrides={"probe_sim": {"z_loop_bandwidth_hz": 40000.0}}),
                        "Nyquist")):
        with pytest.raises(ValueError, match=reason):
            build_emulator(**kw)
