"""Fixtures of the emulator tests: an emulator in this process (wall clock, calls logged) and a channel to it."""

from __future__ import annotations

import sys
from pathlib import Path

import grpc
import pytest
from piezo_daq.emulator import DaqmxEmulator, pcie_6361

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the helper modules beside the tests


@pytest.fixture
def emu():
    e = DaqmxEmulator([pcie_6361()], log_rpcs=True)
    e.start()
    yield e
    e.stop()


@pytest.fixture
def channel(emu):
    ch = grpc.insecure_channel(emu.address)
    yield ch
    ch.close()
