# The graph across two hosts (README "Two machines"): give this file after params.yaml on both
# hosts (piezo-launch --params-file, or the launch file's params_file).
/**/trajectory_generator:
  ros__parameters:
    # The workstation's data reaches this far ahead of the DAQ's clock: a link outage shorter than
    # this loses nothing (the reliable writers resend what the link dropped, the FIFO plays on),
    # a longer one underruns. The feedforward is open loop, so the lead costs only start-up time.
    lead_s: 2.0
    # A stall longer than this on the workstation skips ahead instead of sending the past.
    max_lag_s: 2.5
/**/tube_sim:
  ros__parameters:
    # The DAQ starts its clock once this much is queued (64 blocks: 1.04 s at 63 kS/s). The
    # generator sends its lead as one burst at start; across a link it arrives over a few hundred
    # ms, and a DAQ started on the first 4 blocks would underrun while the rest is in transit.
    prefill_blocks: 64
