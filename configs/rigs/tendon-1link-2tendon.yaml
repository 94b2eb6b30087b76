# True plant of the virtual 1-link / 2-tendon configuration of the experiments (Fig. 5.2a, (5.3)).
kind: tendon
name: tendon-1link-2tendon
links:
  model: one_link
  # Not in the thesis: the first link of the 2-link rig alone (p1 of Table 4.1 less the
  # second link's contribution) with its bearing friction.
  params: {p1: 0.004, fd1: 0.005}
  initial_q_rad: [0.0]
  source: chosen, consistent with tendon-2link-4motor.yaml
tendons:
  s1_m: 0.02
  jacobian_pattern: [[1, -1]]          # (5.3)
  s2_n_per_m: 1550.0
  s3_n_per_m3: 1.48e+8
  damping_n_s_per_m: 3.0               # see tendon-2link-4motor.yaml
  pretension_n: 1.0
actuators:
  pulley_radius_m: 0.02
  inertia_kg_m2: 2.1e-5                # Maxon RE 40 rotor + pulley (see tendon-2link-4motor.yaml)
  viscous_nm_s_per_rad: 1.0e-4
  coulomb_nm: 0.004
  coulomb_speed_rad_s: 2.0
  torque_constant_nm_per_a: 0.0302
  current_limit_a: 11.0
sensors:
  encoder_cpr: 20000
  load_cell: {gain_n_per_code: 0.006, zero_code: 400, noise_n: 0.02}
  seed: 2
simulation:
  substeps: 4
