# The seed's experimental model: a linear electromagnetic motor instead of the piezo stack.
# ESTIMATES, not measured values. F_a = K_f*(V - K_f*d_dot)/R - k_s*d - c_m*d_dot.
name: linear_motor
m1: 0.02
m2: 0.02
actuator:
  kind: linear_motor
  force_constant: 2.0  # N/A
  resistance: 8.0      # ohm
  stiffness: 400.0     # N/m, return spring
  damping: 0.5         # N*s/m, mechanical
  v_min: 0.0
  v_max: 12.0
  max_slew_rate: 1.0e+4  # V/s, driver limit
bristles:
  type: round
  count: 3
  static_fwd: 0.02
  kinetic_fwd: 0.016
  static_bwd: 0.2
  kinetic_bwd: 0.165
  viscous: 0.0
  stribeck_velocity: 5.0e-4
