# Paper Table 2 and eq. 9: charge-driven tube (DC-accurate grounded-load charge amplifier,
# Fig. 1(b)), G_c(s) = k_c prod(s - z_c,m) / prod(s - p_c,n).
# Input: amplifier_input [V] (v_ref of eq. 5); output: measured_position [um].
# Complex numbers are [real, imag] in rad/s.
name: table2_charge
drive: charge
input_unit: V
output_unit: um
gain: 8.096e6
zeros_rad_s:
  - [-85.12, 2530.93]
  - [-85.12, -2530.93]
  - [19505.41, 33323.36]
  - [19505.41, -33323.36]
poles_rad_s:
  - [-33.43, 1325.75]
  - [-33.43, -1325.75]
  - [-13533.10, 3091.28]
  - [-13533.10, -3091.28]
  - [-278.73, 19190.57]
  - [-278.73, -19190.57]
# The pole pair Table 1 does not share: the charge amplifier's own control loop.
amplifier:
  gain: 6.2e-7          # C/V, C_s of eq. 5: v_ref [V] -> charge into the piezo [C] (README: same um/C as Table 1)
  drive_unit: C
  poles_rad_s:
    - [-13533.10, 3091.28]
    - [-13533.10, -3091.28]
