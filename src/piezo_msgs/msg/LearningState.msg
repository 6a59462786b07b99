# Progress of the feedforward's iterative learning (mode: iterative), published on
# `learning_state` after every iteration and on every change of state.

std_msgs/Header header

# waiting (for the trajectory and the drive limits), collecting (the first period of y_d),
# learning, replay (learning disabled: the table is only played), stopped.
string state

# Index of the table now played (0 = the optimal inverse of eq. 8).
uint32 iteration

# Error of the table last measured, in % of range_um: raw rms (sensor noise included),
# repeatable rms (period-averaged) and the rms over the learned harmonics.
float64 raw_rms_error_percent
float64 repeatable_rms_error_percent
float64 band_rms_error_percent

# Measured periods that iteration averaged.
uint32 periods

# What the update did: updated, limited, reverted, stopped, idle ('' before the first).
string action

# Why learning stopped ('' while learning): no_improvement, max_iterations, learning_disabled.
string stop_reason

# Iteration whose table is kept when learning stops (-1 before).
int32 best_iteration

# First sample at which the newest table is played [samples].
uint64 table_start_sample

# Trajectory period the table covers [samples], and how many harmonics are learned.
uint64 period_samples
uint32 learned_harmonics
