"""An NI-DAQmx device emulator that serves NI's gRPC Device Server protocol (the ``nidaqmx_grpc.NiDAQmx`` service).

The real ``nidaqmx`` client talks to it exactly as to NI's server on another machine
(``nidaqmx.Task(grpc_options=...)``), so the driver is tested end to end through NI's own library.
It is also a virtual DAQ for users without hardware.

- :mod:`~piezo_daq.emulator.device`: the cards, tasks and the sample clock (pure; DAQmx semantics), over
  :mod:`~piezo_daq.emulator.spec` (the card's description, backends), :mod:`~piezo_daq.emulator.clock`
  (device time), :mod:`~piezo_daq.emulator.tasks` (channels, devices, tasks),
  :mod:`~piezo_daq.emulator.ao_path`, :mod:`~piezo_daq.emulator.ai_path`,
  :mod:`~piezo_daq.emulator.events` (every N samples, done, sample clock) and
  :mod:`~piezo_daq.emulator.triggers` (digital edge start and reference triggers, PFI edges);
- :mod:`~piezo_daq.emulator.attributes`: the DAQmx attributes the cards answer;
- :mod:`~piezo_daq.emulator.plant`: amplifier, tube and sensor behind each AO channel (pure);
- :mod:`~piezo_daq.emulator.server`: the gRPC service, fault injection (:class:`DaqmxEmulator`), every call
  (unary or an event stream) through :mod:`~piezo_daq.emulator.interceptor`;
- :mod:`~piezo_daq.emulator.cli`: the ``daq_emulator`` executable;
- :mod:`~piezo_daq.emulator.process`: start it in this process or in its own (:class:`EmulatorProcess`).
"""

from piezo_daq.emulator.control_service import control
from piezo_daq.emulator.device import DeviceModel
from piezo_daq.emulator.process import EmulatorProcess, start_emulator
from piezo_daq.emulator.server import DaqmxEmulator
from piezo_daq.emulator.spec import DeviceSpec, LoopbackBackend, pcie_6361

__all__ = ["DaqmxEmulator", "DeviceModel", "DeviceSpec", "EmulatorProcess", "LoopbackBackend", "control",
           "pcie_6361", "start_emulator"]
