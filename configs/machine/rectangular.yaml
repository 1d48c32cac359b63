# Rectangular bristles, three per block (the seed's Fig. 9), levels and stiffness DERIVED from the
# geometry below (docs/bristle_model.md). ESTIMATES, not measured values: the seed gives no numbers.
# The flat strip is mounted with a larger relative deflection (5 % of its length against 1 % for the
# round wire); large deflection weakens the forward/backward difference, which keeps the seed's
# finding that round bristles are faster. The seed's rigid rectangular machine is `seed_rectangular`.
# Written by tools/machine_presets.py from worm_env.bristle.GEOMETRY_ESTIMATES; do not edit the
# numbers by hand. Normal force per bristle, kinetic: 43.90 mN sliding forward, 118.92 mN backward.
name: rectangular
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
  type: rectangular
  count: 3
  static_fwd: 0.0123873  # N per bristle, from the geometry
  kinetic_fwd: 0.0109746  # N per bristle, from the geometry
  static_bwd: 0.0429973  # N per bristle, from the geometry
  kinetic_bwd: 0.0297301  # N per bristle, from the geometry
  viscous: 0.0
  stribeck_velocity: 5.0e-4  # m/s
  geometry:
    width: 0.0005  # m, in the plane of the wall
    thickness: 0.0001  # m, the bending direction
    free_length: 0.01  # m
    mount_angle_deg: 70.0  # deg to the pipe axis, leaning backward
    preload: 0.0005  # m, radial interference: free tip height minus the wall's
    youngs_modulus: 2.0e+11  # Pa, spring steel (handbook)
    mu_static: 0.3  # tip on the wall, steel on steel (handbook 0.15-0.6)
    mu_kinetic: 0.25
terms:
  bristle_compliance:
    stiffness: 18491.4  # N/m per bristle, pre-sliding stiffness from the geometry
