# True plant of the Ch.4 simulation setup: 2 planar links driven by 6 tendons (Fig. 4.1).
kind: tendon
name: tendon-2link-6tendon
links:
  model: planar_two_link
  params: {p1: 0.006, p2: 0.003, p3: 0.002, fd1: 0.005, fd2: 0.001}   # Table 4.1
  initial_q_rad: [0.5, 0.5]            # Sec. 4: "initial positions of each link being set to 0.5 rad"
  source: Table 4.1
tendons:
  s1_m: 0.015                          # Table 4.1
  jacobian_pattern: [[1, -1, 1, -1, 1, -1], [0, 0, -1, 1, 1, -1]]   # (4.4)
  s2_n_per_m: 7907.5                   # Table 4.1
  s3_n_per_m3: 1.7898e+8               # Table 4.1
  damping_n_s_per_m: 3.0               # not in the thesis, as for the Ch.5 rig
  pretension_n: 1.0
actuators:
  # Sec. 4: 10 g cm^2 motors, 0.25e-3 N m s/rad, 1/32 gearbox, 10 cm pulleys. theta is the
  # motor-shaft angle, so R_a = 0.1 m / 32 (tendon travel per motor radian).
  pulley_radius_m: 0.003125
  inertia_kg_m2: 1.0e-6
  viscous_nm_s_per_rad: 2.5e-4
  coulomb_nm: 0.0
  # Not in the thesis for Ch.4: the Ch.5 amplifiers and motor constant are assumed.
  torque_constant_nm_per_a: 0.0302
  current_limit_a: 11.0
  source: Sec. 4 (motor, gearbox, pulley); amplifier assumed as in Sec. 5.1
sensors:
  encoder_cpr: 20000
  load_cell: {gain_n_per_code: 0.03, zero_code: 400, noise_n: 0.05}   # larger cells: up to ~233 N
  seed: 3
simulation:
  substeps: 4
