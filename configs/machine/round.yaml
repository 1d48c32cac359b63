# Round bristles, three per block (the seed's Figs. 6-8), their levels and stiffness DERIVED from
# the bristle geometry below (docs/bristle_model.md): an inclined spring-steel wire preloaded against
# the pipe wall, solved as an elastica with wall friction. ESTIMATES, not measured values: the seed
# gives no geometry and no numbers. Compliant contact: the geometry's pre-sliding stiffness is on
# (terms.bristle_compliance). The seed's own rigid machine is `seed`.
# Written by tools/machine_presets.py from worm_env.bristle.GEOMETRY_ESTIMATES; do not edit the
# numbers by hand. Normal force per bristle, kinetic: 21.76 mN sliding forward, 93.07 mN backward.
name: round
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
  count: 3
  static_fwd: 0.00606462  # N per bristle, from the geometry
  kinetic_fwd: 0.00544111  # N per bristle, from the geometry
  static_bwd: 0.041507  # N per bristle, from the geometry
  kinetic_bwd: 0.0232678  # N per bristle, from the geometry
  viscous: 0.0
  stribeck_velocity: 5.0e-4  # m/s
  geometry:
    wire_diameter: 0.0002  # m, each wire
    free_length: 0.01  # m
    mount_angle_deg: 70.0  # deg to the pipe axis, leaning backward
    preload: 0.0001  # m, radial interference: free tip height minus the wall's
    youngs_modulus: 2.0e+11  # Pa, spring steel (handbook)
    mu_static: 0.3  # tip on the wall, steel on steel (handbook 0.15-0.6)
    mu_kinetic: 0.25
terms:
  bristle_compliance:
    stiffness: 72293.5  # N/m per bristle, pre-sliding stiffness from the geometry
