"""daq_emulator's command line: parameters as the simulator resolves them, PORT on stdout, errors with exit 2."""

from __future__ import annotations

import subprocess

import pytest
from piezo_daq.emulator.cli import build_emulator, parse_overrides
from piezo_daq.emulator.process import EmulatorProcess, emulator_command


def test_overrides_parse_as_ros2_param_does():
    assert parse_overrides(["tube_sim.seed:=3", "amplifier.drive_mode:=charge", "tube_sim.sensor_noise_rms:=0.0"]) \
        == {"tube_sim": {"seed": 3, "sensor_noise_rms": 0.0}, "amplifier": {"drive_mode": "charge"}}
    for bad in ("seed:=3", "feedforward.mode:=dc_gain", "tube_sim.seed=3"):
        with pytest.raises(ValueError, match="expected amplifier.PARAM"):
            parse_overrides([bad])


def test_each_axis_takes_its_namespaces_sections_and_one_namespace_gets_distinct_seeds(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**/tube_sim:\n  ros__parameters:\n    seed: 10\n    sensor_noise_rms: 0.03\n"
                 "/piezo_y/tube_sim:\n  ros__parameters:\n    seed: 20\n"
                 "/**/amplifier:\n  ros__parameters:\n    output_voltage_limit_v: 250.0\n")
    emu = build_emulator([str(f)], axes=["/piezo_x", "/piezo_y"], drive_mode="charge_dc_accurate")
    plants = emu.model.device("Dev1").backend.plants
    assert [p.tube_params["seed"] for p in plants] == [10, 20]
    assert all(p.amplifier_params["drive_mode"] == "charge_dc_accurate" for p in plants)
    assert all(p.amplifier_params["output_voltage_limit_v"] == 250.0 for p in plants)
    one = build_emulator([str(f)], namespace="/piezo", overrides={"tube_sim": {"seed": 5}})
    assert [p.tube_params["seed"] for p in one.model.device("Dev1").backend.plants] == [5, 6]
    with pytest.raises(ValueError, match="3 axes but Dev1 has 2 AO channels"):
        build_emulator(axes=["/a", "/b", "/c"])


def test_the_executable_prints_its_port_and_refuses_bad_arguments(tmp_path):
    with EmulatorProcess("--backend", "loopback", "--clock", "paced") as emu:
        assert emu.alive() and emu.port > 0
        assert emu.state()["clock"] == "paced"
    assert emu.proc.returncode == 0
    bad = subprocess.run(emulator_command() + ["--port", "0", "-p", "feedforward.mode:=x"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "bad override" in bad.stderr


def test_pfi_period_puts_a_square_wave_on_the_named_line_of_the_device_and_bad_ones_exit_2(capsys):
    from piezo_daq.emulator.cli import main

    emu = build_emulator(backend="loopback", device="Dev3", pfi_periods={"PFI8": 0.25})
    assert emu.model.pfi_periods == {"dev3/pfi8": 0.25}
    assert main(["--backend", "loopback", "--pfi-period", "PFI0"]) == 2
    assert "--pfi-period wants PFI<n>=SECONDS, got 'PFI0'" in capsys.readouterr().err
    assert main(["--backend", "loopback", "--pfi-period", "PFI0=-1"]) == 2
    assert "PFI periods must be > 0 s" in capsys.readouterr().err
