# Double-round bristles (two round tips per bristle), three per block.
# ESTIMATES, not measured values: the seed gives no numbers. Two tips press on the wall, so both
# levels are higher than for round bristles while the forward/backward ratio stays large.
name: double_round
m1: 0.005
m2: 0.005
actuator:
  kind: piezo
  stiffness: 5.0e+7
  damping: 35.0
  gain: 1.08e-7
  v_min: 0.0
  v_max: 150.0
  capacitance: 1.5e-6
  max_current: 0.375
bristles:
  type: double_round
  count: 3
  static_fwd: 0.007
  kinetic_fwd: 0.0058
  static_bwd: 0.060
  kinetic_bwd: 0.050
  viscous: 0.0
  stribeck_velocity: 5.0e-4
