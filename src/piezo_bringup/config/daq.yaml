# Defaults of the graph with the DAQ card (hardware:=daq, piezo-launch / piezo-experiment --hardware daq),
# given after params.yaml and before your own files (which win over it).
#
# A PCIe-6361 makes its sample clock as its 100 MHz timebase over a whole divisor: params.yaml's
# 63000 Hz (the simulator's rate) would run 1e8 / 1587 = 63011.97 Hz, 190 ppm off what every other
# node assumes, and daq_driver refuses it (card_rate: refuse). 62500 Hz = 1e8 / 1600 is made
# exactly. With daq_driver card_rate: follow, the graph runs whatever rate the card makes instead.
/**:
  ros__parameters:
    sample_rate_hz: 62500.0
