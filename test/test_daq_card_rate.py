"""The rate the card really runs: daq_driver refuses a rate its card cannot make, or the whole graph follows the card.

A PCIe-6361 (and the emulator) makes its sample clock as its 100 MHz timebase over a whole divisor: 63000 Hz
runs 1e8 / 1587 = 63011.97 Hz. By default (``card_rate: refuse``) the driver refuses such a rate at configure,
naming both rates and the nearest ones the card makes exactly (62500 Hz below); with ``card_rate: follow``
``piezo-launch`` asks the card first and every node runs, and stamps its streams with, the card's rate.
The driver and the launcher run as real processes; the emulator in another (``daq_emulator --port 0``).
"""

from __future__ import annotations

import os
import signal
import subprocess

from daq_helpers import CONFIGURE, collect, driver, emulator, set_parameters, state, value
from diagnostic_msgs.msg import DiagnosticStatus
from piezo_bringup.launcher import resolve_executable

from piezo_msgs.msg import TrackingReport, Waveform

FQN = "/piezo/daq_driver"
CARD_HZ = 1e8 / 1587   # what the emulated 100 MHz timebase makes of 63000 Hz


def refusals(diags) -> list[str]:
    return [s.message for arr in diags for s in arr.status
            if "daq_driver" in s.name and s.level >= DiagnosticStatus.ERROR and "configure" in s.message]


def test_a_rate_the_card_cannot_make_is_refused_at_configure_naming_both_rates_and_the_exact_ones(test_node,
                                                                                                   tmp_path):
    diags, _, _ = collect(test_node)
    log = tmp_path / "drv.log"
    with emulator(log_path=tmp_path / "emu.log") as emu, \
            driver(emu.address, "sample_rate_hz:=63000.0", log_path=log) as proc:
        lc = test_node.lifecycle()
        assert not lc.transition(FQN, CONFIGURE, 20.0)
        assert state(test_node, FQN) == "unconfigured"
        named = ("sample_rate_hz 63000 Hz", "it runs 63011.9723 Hz", "+190.0 ppm", "exactly: 62500 Hz and 78125 Hz",
                 "card_rate: follow")
        assert test_node.spin_until(lambda: any(all(p in m for p in named) for m in refusals(diags)), 10.0), \
            refusals(diags)
        assert test_node.spin_until(lambda: all(p in log.read_text(errors="replace") for p in named), 10.0)
        assert emu.state()["sessions"] == []   # refused: its tasks were cleared, nothing streams
        # The same driver at a rate the card makes exactly configures: the refusal was the rate.
        assert all(r.successful for r in set_parameters(test_node, FQN, sample_rate_hz=62500.0))
        assert lc.transition(FQN, CONFIGURE, 20.0)
        assert test_node.spin_until(lambda: value(diags, "sample_clock_hz") == "62500.000000", 10.0)
        assert proc.poll() is None


def test_with_card_rate_follow_every_node_runs_and_stamps_the_cards_rate(test_node, tmp_path):
    """``piezo-launch --hardware daq`` with the graph at 63000 Hz and ``card_rate: follow`` (batch, paced card)."""
    ns = "/piezo_rate"
    # The graph's upstream producers start when their readers are there, and a reader here would count as
    # one: desired_position and amplifier_input are subscribed once the stream runs.
    got = {"measured_position": test_node.collect(Waveform, f"{ns}/measured_position")}
    reports = test_node.collect(TrackingReport, f"{ns}/tracking", qos=100)
    rate_file = tmp_path / "rate.yaml"
    rate_file.write_text("/**:\n  ros__parameters:\n    sample_rate_hz: 63000.0\n")
    log_path = tmp_path / "launcher.log"
    with emulator("--clock", "paced", log_path=tmp_path / "emu.log") as emu, open(log_path, "wb") as log:
        cmd = [str(resolve_executable("piezo_bringup", "launcher")), "--namespace", ns, "--hardware", "daq", "--batch",
               "--params-file", str(rate_file), "-p", f"daq_driver.grpc_address:={emu.address}",
               "-p", "daq_driver.card_rate:=follow", "-p", "daq_driver.realtime:=false"]
        launcher = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env=dict(os.environ))
        try:
            ok = test_node.spin_until(lambda: (len(got["measured_position"]) >= 5 and reports)
                                      or launcher.poll() is not None, 90.0)
            assert ok and launcher.poll() is None, log_path.read_text(errors="replace")[-3000:]
            got.update({t: test_node.collect(Waveform, f"{ns}/{t}") for t in ("desired_position", "amplifier_input")})
            ok = test_node.spin_until(lambda: all(len(v) >= 3 for v in got.values()) or launcher.poll() is not None,
                                      60.0)
            assert ok and launcher.poll() is None, log_path.read_text(errors="replace")[-3000:]
        finally:
            if launcher.poll() is None:
                os.killpg(launcher.pid, signal.SIGINT)
            launcher.wait(30.0)
    text = log_path.read_text(errors="replace")
    assert "card_rate follow: the card cannot make sample_rate_hz 63000 Hz: it runs 63011.9723 Hz" in text
    for topic, blocks in got.items():
        assert {b.sample_rate for b in blocks} == {CARD_HZ}, topic
    assert {r.sample_rate for r in reports} == {CARD_HZ}
    assert "configure refused" not in text and "bad_rate" not in text
