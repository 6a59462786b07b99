# daq_driver on one axis: a PCIe-6361-like card, AO0 -> amplifier input, sensor -> AI0 (differential).
# Give it after the graph's params.yaml and daq.yaml (62500 S/s, a rate the card makes exactly; node-specific
# sections win over "/**"):
#   ros2 run piezo_daq daq_driver --ros-args -r __ns:=/piezo \
#     --params-file <share>/piezo_bringup/config/params.yaml --params-file <share>/piezo_bringup/config/daq.yaml \
#     --params-file <share>/piezo_daq/config/daq_driver.yaml
# Against the emulator instead of a card: `ros2 run piezo_daq daq_emulator --port 31763` and
# grpc_address: 127.0.0.1:31763 (an NI gRPC Device Server on the card's machine works the same way).
/**/daq_driver:
  ros__parameters:
    device: Dev1
    ao_channel: ao0
    ai_channel: ai0
    ao_range_v: 10.0            # no sample outside +-10 V is ever written
    ai_range_v: 10.0
    ai_terminal_config: DIFF
    sensor_gain_um_per_v: 1.0   # position = 1.0 um/V * AI + 0 um (a +-10 um sensor on +-10 V)
    sensor_offset_um: 0.0
    grpc_address: ''            # '' = the local NI-DAQmx driver
    drive_mode: voltage         # the real amplifier: its gain and limits feed drive_limits
    amplifier_gain: 20.0        # V/V (charge amplifiers: C/V); 0 = the model file's
    output_voltage_limit_v: 300.0
    output_current_limit_a: 0.1
    load_capacitance_f: 1.5e-08
    prefill_blocks: 4           # 66 ms of output queued at 62.5 kS/s, 1024-sample blocks
    card_rate: refuse           # a sample_rate_hz the card cannot make: refuse, or follow (the graph runs its rate)
    realtime: true
