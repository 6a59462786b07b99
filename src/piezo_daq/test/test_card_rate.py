"""Which rates a card's timebase makes (piezo_daq.clocks), and asking the emulated card (piezo_daq.rate_probe)."""

from __future__ import annotations

import pytest
from piezo_daq.clocks import CardRate, exact_rates_near
from piezo_daq.emulator import EmulatorProcess
from piezo_daq.rate_probe import probe_card_rate_of
from piezo_model.parameters import defaults


def test_the_nearest_exact_rates_of_a_100_mhz_timebase_are_its_whole_divisors_in_hz():
    # 63000 Hz needs 1e8 / 63000 = 1587.3 ticks; the whole-Hz rates a whole divisor makes are the divisors of
    # 1e8 = 2^8 5^8: 62500 (1e8 / 1600) below, 78125 (1e8 / 1280) above, none between.
    assert exact_rates_near(63000.0, 100e6) == (62500.0, 78125.0)
    assert exact_rates_near(62500.0, 100e6) == (62500.0, 62500.0)    # already exact
    assert exact_rates_near(100_000.0, 100e6) == (100_000.0, 100_000.0)
    assert exact_rates_near(87_300.0, 100e6) == (80_000.0, 100_000.0)
    assert exact_rates_near(20e6, 20e6) == (20e6, 20e6)
    # A timebase that is no whole number of Hz: the nearest timebase / n on either side.
    below, above = exact_rates_near(63000.0, 100e6 + 0.5)
    assert below == pytest.approx((100e6 + 0.5) / 1588) and above == pytest.approx((100e6 + 0.5) / 1587)
    with pytest.raises(ValueError, match="positive"):
        exact_rates_near(0.0, 100e6)


def test_a_rate_the_card_does_not_make_is_described_with_both_rates_the_offset_and_the_exact_ones():
    made = 1e8 / 1587
    clock = CardRate(63000.0, made, 100e6)
    assert not clock.matches
    assert clock.offset_ppm == pytest.approx(190.0, abs=0.05)
    assert clock.exact_near == (62500.0, 78125.0)
    assert clock.describe() == ("the card cannot make sample_rate_hz 63000 Hz: it runs 63011.9723 Hz (+190.0 ppm, "
                                "its 100 MHz timebase / 1587); the nearest rates it makes exactly: 62500 Hz and "
                                "78125 Hz")
    assert clock.refusal() == clock.describe() + (". Set sample_rate_hz to a rate it makes exactly for the whole "
                                                  "graph, or daq_driver card_rate: follow to run the whole graph at "
                                                  "the card's rate")
    # Exact, or within the streams' tolerance (1e-9 relative): nothing to say.
    assert CardRate(62500.0, 62500.0, 100e6).matches and CardRate(62500.0, 62500.0, 100e6).describe() == ""
    assert CardRate(62500.0, 62500.0 * (1 + 5e-10), 100e6).matches
    assert not CardRate(62500.0, 62500.0 * (1 + 5e-9), 100e6).matches
    # A card that does not say its timebase: both rates, no nearest ones.
    assert CardRate(63000.0, made, 0.0).describe() == ("the card cannot make sample_rate_hz 63000 Hz: it runs "
                                                       "63011.9723 Hz (+190.0 ppm)")


@pytest.mark.parametrize("requested,made", [(63000.0, 1e8 / 1587), (62500.0, 62500.0)])
def test_the_emulated_card_is_asked_which_rate_it_makes(requested, made):
    values = dict(defaults("daq_driver"), sample_rate_hz=requested)
    with EmulatorProcess() as emu:
        clock = probe_card_rate_of(dict(values, grpc_address=emu.address))
        sessions = emu.state()["sessions"]
    assert (clock.requested_hz, clock.made_hz, clock.timebase_hz) == (requested, made, 100e6)
    assert sessions == []  # the throwaway tasks are cleared
