# The seed's own machine ("Simulation of worm-like machine"): round bristles, three per block, RIGID
# bristle contact (no pre-sliding compliance). The seed's figures (`worm-sim paper`), the seed-claim
# tests and the committed SAC policy use it. ESTIMATES, not measured values: the seed paper gives no
# numbers. Masses, piezo stack and amplifier follow docs/formats.md (machine config) (piezo stacks of
# 0-150 V: 7-40 um stroke, 30-60 N/um). Friction levels are chosen so that, as the seed reports, round
# bristles make the machine faster than rectangular ones (stronger forward/backward friction
# difference). The `round` preset is this machine with levels and stiffness derived from a bristle
# geometry instead (docs/bristle_model.md).
name: seed
m1: 0.005              # kg, front block (bristle block + half the actuator)
m2: 0.005              # kg, rear block
actuator:
  kind: piezo
  stiffness: 5.0e+7    # N/m, k_p
  damping: 35.0        # N*s/m, c_p (internal)
  gain: 1.08e-7        # m/V, free stroke per volt (n_layers * d33)
  v_min: 0.0           # V
  v_max: 150.0         # V
  capacitance: 1.5e-6  # F
  max_current: 0.375   # A: |dV/dt| <= max_current / capacitance = 2.5e+5 V/s
bristles:
  type: round
  count: 3             # bristles per block
  static_fwd: 0.004    # N per bristle, adhesive part, sliding forward
  kinetic_fwd: 0.0033  # N per bristle, Coulomb level, sliding forward
  static_bwd: 0.040    # N per bristle, sliding backward
  kinetic_bwd: 0.033   # N per bristle
  viscous: 0.0         # N*s/m per bristle (the seed's Fig. 5 switches it on)
  stribeck_velocity: 5.0e-4  # m/s
