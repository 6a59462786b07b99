# Paper Table 1 and eq. 9: voltage-driven tube, G_v(s) = k_v prod(s - z_v,m) / prod(s - p_v,n).
# Input: amplifier_input [V] (the DAQ output feeding the amplifier); output: measured_position [um].
# Complex numbers are [real, imag] in rad/s.
name: table1_voltage
drive: voltage
input_unit: V
output_unit: um
gain: 6.512e6
zeros_rad_s:
  - [-82.77, 2535.17]
  - [-82.77, -2535.17]
  - [17376.26, 33162.90]
  - [17376.26, -33162.90]
poles_rad_s:
  - [-32.06, 1336.92]
  - [-32.06, -1336.92]
  - [-9666.62, 0.0]
  - [-309.54, 19189.82]
  - [-309.54, -19189.82]
  - [-30669.86, 0.0]
# The part of the table that belongs to the amplifier, not to the tube: the two real
# poles that Table 2 does not share (README, "Where each part of the model lives").
# piezo_charge_amp emulates them; piezo_plant_sim simulates the rest.
amplifier:
  gain: 20.0            # V/V, amplifier_input [V] -> voltage across the piezo [V]
  drive_unit: V
  poles_rad_s:
    - [-9666.62, 0.0]
    - [-30669.86, 0.0]
