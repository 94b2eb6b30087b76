description: Controller side of the 1-link / 2-tendon experiment.
model:
  link_model: one_link
  s1_m: 0.02
  jacobian_pattern: [[1, -1]]
  pulley_radius_m: 0.02
  bias_tension_n: 5.0
  min_tension_n: 2.0
  initial_estimates: {}
hardware:
  encoder_cpr: 20000
  load_cell: {gain_n_per_code: 0.006, zero_code: 400}
  torque_constant_nm_per_a: 0.0302
  current_limit_a: 11.0
laws:
  pid: {kp: 70, kd: 0.5, ki: 5, derivative_cutoff_rad_s: 200, source: Table 5.1 (first link)}
  feedforward:
    alpha1: 2.4
    alpha2: 80
    alpha3: 0.001
    k: 4
    Ks: 0.93
    Gamma: [0.001, 0.0001]
    source: Table 5.2 with alpha2 and Gamma changed (docs/spine.md)
