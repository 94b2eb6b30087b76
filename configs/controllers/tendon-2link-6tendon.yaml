description: Controller side of the Ch.4 six-tendon setup.
model:
  link_model: planar_two_link
  s1_m: 0.015
  jacobian_pattern: [[1, -1, 1, -1, 1, -1], [0, 0, -1, 1, 1, -1]]
  pulley_radius_m: 0.003125
  bias_tension_n: 5.0
  min_tension_n: 2.0
  initial_estimates: {}
hardware:
  encoder_cpr: 20000
  load_cell: {gain_n_per_code: 0.03, zero_code: 400}
  torque_constant_nm_per_a: 0.0302
  current_limit_a: 11.0
laws:
  pid: {kp: [20, 20], kd: [0.14, 0.03], ki: [1.4, 1.4], derivative_cutoff_rad_s: 200,
        source: Table 5.1 scaled by (0.02^2/0.02)/(0.015^2/0.003125) to the same link stiffness}
  feedforward:
    alpha1: 2.4
    alpha2: 80
    alpha3: 0.001
    k: 4
    Ks: 0.93
    Gamma: [0.001, 0.005, 0.0007, 0.00001, 0.0001]
    source: as the Ch.5 rig (docs/spine.md)
