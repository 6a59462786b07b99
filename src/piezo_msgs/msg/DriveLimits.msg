# What the hardware side (the amplifier emulation, or a DAQ driver for a real amplifier) can put
# out, published latched (reliable, transient local, depth 1) on `drive_limits` when it is
# configured. The feedforward's saturation check and the iterative learning read it, so the
# limits they predict against are the ones the amplifier enforces.

std_msgs/Header header

# What the amplifier delivers: "voltage" (across the piezo) or "charge" (into it).
string drive_quantity

# Unit of the drive: "V" or "C".
string drive_unit

# Static gain from amplifier_input [V] to the drive [V/V or C/V] (C_s of eq. 5 for charge).
float64 gain

# V_lim: the output swing is +-this [V].
float64 output_voltage_limit_v

# I_lim: the largest output current [A]; into C_L it is a slew limit I_lim / C_L.
float64 output_current_limit_a

# C_L: capacitance of the piezo [F].
float64 load_capacitance_f

# Largest |amplifier_input| the DAQ can write [V]; 0 = no range of its own.
float64 input_range_v
