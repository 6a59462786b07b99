"""NI-DAQmx driver for the piezo tube, and an NI-DAQmx device emulator that speaks NI's gRPC protocol.

- ``daq_driver`` (:mod:`piezo_daq.driver_node`): a lifecycle node in place of ``amplifier`` +
  ``tube_sim``: subscribes ``amplifier_input``, writes it through one hardware-timed AO task, reads
  one AI task on the AO sample clock, publishes ``measured_position`` with the same indices.
  The work is pure: :mod:`piezo_daq.driver_core` (streaming, alignment of axes, clipping, ramps,
  faults; one module per piece, listed there) over :mod:`piezo_daq.daqmx_io` (the ``nidaqmx`` tasks,
  local driver or gRPC);
  its parameters are :mod:`piezo_daq.parameters`.
- ``daq_emulator`` (:mod:`piezo_daq.emulator`): a PCIe-6361-like card behind NI's gRPC Device Server
  protocol, with our amplifier and tube behind each AO channel.
- :mod:`piezo_daq.bench`: the driver + emulator throughput benchmark.
"""
