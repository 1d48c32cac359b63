# The seed's machine with rectangular bristles (its Fig. 9), three per block, RIGID bristle contact:
# the second case of `worm-sim paper`. ESTIMATES, not measured values: the seed gives no numbers. A
# flat bristle tip drags more when sliding forward and grips less when pushed backward than a round
# one, so the friction difference that drives the machine is smaller; this keeps the seed's finding
# that round bristles are faster. The `rectangular` preset derives its levels from a geometry instead.
name: seed_rectangular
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
  type: rectangular
  count: 3
  static_fwd: 0.009
  kinetic_fwd: 0.0075
  static_bwd: 0.030
  kinetic_bwd: 0.025
  viscous: 0.0
  stribeck_velocity: 5.0e-4
