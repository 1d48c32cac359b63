# Double-round bristles (two round wires per bristle), three per block, levels and stiffness DERIVED
# from the geometry below (docs/bristle_model.md). ESTIMATES, not measured values: the seed gives no
# numbers. Two thinner wires side by side: a softer bristle than the single round wire, the same
# forward/backward ratio at the same relative preload.
# Written by tools/machine_presets.py from worm_env.bristle.GEOMETRY_ESTIMATES; do not edit the
# numbers by hand. Normal force per bristle, kinetic: 17.83 mN sliding forward, 76.24 mN backward.
name: double_round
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
  type: double_round
  count: 3
  static_fwd: 0.00496814  # N per bristle, from the geometry
  kinetic_fwd: 0.00445736  # N per bristle, from the geometry
  static_bwd: 0.0340026  # N per bristle, from the geometry
  kinetic_bwd: 0.019061  # N per bristle, from the geometry
  viscous: 0.0
  stribeck_velocity: 5.0e-4  # m/s
  geometry:
    wire_diameter: 0.00016  # m, each wire
    free_length: 0.01  # m
    mount_angle_deg: 70.0  # deg to the pipe axis, leaning backward
    preload: 0.0001  # m, radial interference: free tip height minus the wall's
    youngs_modulus: 2.0e+11  # Pa, spring steel (handbook)
    mu_static: 0.3  # tip on the wall, steel on steel (handbook 0.15-0.6)
    mu_kinetic: 0.25
terms:
  bristle_compliance:
    stiffness: 85287.8  # N/m per bristle, pre-sliding stiffness from the geometry
