# What the controller knows about the 2-link / 4-motor rig, and the gains of each law.
description: Controller side of the Ch.5 experiment. J_j, R_a and the sensor scalings are known;
  link parameters are estimated (initial estimates 0, Sec. 5.1).
model:
  link_model: planar_two_link
  s1_m: 0.02
  jacobian_pattern: [[1, -1, 1, -1], [0, 0, -1, 1]]
  pulley_radius_m: 0.02
  bias_tension_n: 5.0                  # f_b along the null vector [1,1,1,1] of J_j^T
  min_tension_n: 2.0                   # no commanded tension below this
  bias_smoothing_n: 0.2
  initial_estimates: {}                # all zero, as in Sec. 5.1
  tendon_curve:                        # (5.1); what the model-based laws assume (issue: calibration)
    s2_n_per_m: 1550.0
    s3_n_per_m3: 1.48e+8
    source: (5.1)
hardware:
  encoder_cpr: 20000
  load_cell: {gain_n_per_code: 0.006, zero_code: 400}
  torque_constant_nm_per_a: 0.0302
  current_limit_a: 11.0
laws:
  pid:                                 # Table 5.1
    kp: [70, 70]
    kd: [0.5, 0.1]
    ki: [5, 5]
    derivative_cutoff_rad_s: 200
    source: Table 5.1; derivative filter cut-off chosen (encoder-quantisation noise)
  feedforward:                         # Table 5.2
    alpha1: 2.4
    alpha2: 80
    alpha3: 0.001
    k: 4
    Ks: 0.93
    Gamma: [0.001, 0.005, 0.0007, 0.00001, 0.0001]
    source: Table 5.2
  psfb:                                # sampled-data PSFB at 1 kHz (issue 9; docs/psfb_sampled.md)
    # link gains placed per eigen-direction of the nominal M(q0) = [[0.01, 0.005], [0.005, 0.003]]
    # (controllers.psfb_sampled.modal_link_gains(M, [70, 40], 0.7, 150)): heavy direction
    # w_n = 40 rad/s, zeta = 0.7; light direction (links 1, 2 in opposition) w_n = 70 rad/s;
    # filter pole k a2 + a3 = 150 rad/s.
    alpha1: 28.571429
    alpha2: 14.999
    alpha3: 0.01
    k: 10
    Ks: [[0.854658, 0.391846], [0.391846, 0.306074]]
    Gamma: [0.5, 0.5, 0.5, 0.05, 0.05]
    # tension loop: physical tendon spring kept (kappa = 1), damped through the velocity estimate
    kappa: 1.0
    KL: 250                            # 1/s; K_L J_n = 5e-3 N m s/rad
    Kf: 60                             # 1/s
    J_design: 2.0e-5                   # kg m^2, the engineer's nominal motor + pulley inertia
    kf1: 6000                          # A_0 (3.24) as a velocity observer: double pole at 3000 rad/s
    kf2: 9.0e+6                        # (w_o T = 3: the RMS minimum of a w_o sweep, docs/psfb_sampled.md)
    Gamma1: 1.0e-5                     # J, B adaptation (S.5), from zero
    source: placed with `hil analyze` (docs/psfb_sampled.md, Sec. 4)
  psfb-observer:                       # sampled extended PSFB (Sec. 3.3 measurements: q and f only; docs/psfb_sampled.md Sec. 10)
    # the psfb set: the law is psfb with the motor angle from the tension and q (O.1)
    alpha1: 28.571429
    alpha2: 14.999
    alpha3: 0.01
    k: 10
    Ks: [[0.854658, 0.391846], [0.391846, 0.306074]]
    Gamma: [0.5, 0.5, 0.5, 0.05, 0.05]
    kappa: 1.0
    KL: 250
    Kf: 60
    J_design: 2.0e-5
    kf1: 6000
    kf2: 9.0e+6
    Gamma1: 1.0e-5
    source: the psfb set (this file), checked with `hil analyze --controller psfb-observer --strict`
  fsfb:                                # sampled-data FSFB at 1 kHz (docs/psfb_sampled.md Sec. 11); the printed law is fsfb-thesis
    # link law (2.10) on estimated q': M e'' + K_p e' + (alpha K_p + I) e = 0 with the nominal
    # M(0) = [[0.01, 0.005], [0.005, 0.003]]; K_p = V diag(2 zeta w_i m_i) V^T per eigen-direction
    # (light w = 70 rad/s, heavy 40 rad/s, zeta = 0.7), alpha = 26 puts both at those frequencies
    # (link-loop eigenvalues -49 +- 51.6j, -28 +- 27.4j 1/s)
    alpha: 26
    Kp: [[0.563554, 0.273175], [0.273175, 0.181109]]
    phi_hat: [0.0048, 0.0024, 0.0016, 0.004, 0.0008]   # 0.8 x the rig's (Sec. 4.1: 80 % estimates)
    J_hat: 1.68e-5                     # 0.8 x 2.1e-5
    B_hat: 8.0e-5                      # 0.8 x 1e-4
    # actuator step (S.0)-(S.3): the psfb set of this file
    kappa: 1.0
    KL: 250
    Kf: 60
    J_design: 2.0e-5
    kf1: 6000
    kf2: 9.0e+6
    velocity_cutoff_rad_s: 500         # dirty derivative of q (controllers/fsfb.py)
    source: placed per eigen-direction (docs/psfb_sampled.md Sec. 11), checked with `hil analyze --controller fsfb --strict`
  psfb-thesis:                              # Table 5.4
    alpha1: 12
    alpha2: 0.9
    alpha3: 0.01
    k: 3.9
    Ks: 1.15
    Kf: 0.01
    KL: 0.35
    kf1: 0.003
    kf2: 0.01
    Gamma: [0.1, 0.3, 0.01, 0.01, 0.01]
    Gamma1: 1.0e-6
    Gamma2: 1.0e-6
    source: Table 5.4 (kf1 = 0.003, kf2 = 0.01 where the printed table repeats itself)
  replay:
    table: replay_bias.csv               # t, tau_1..tau_4 (N m), packaged beside this file
    after_end: hold
  calibrate:                           # tendon-stiffness excitation (issue 5, controllers/calibrate.py)
    # links held at the pose of reset by PID; Table 5.1's gains are unstable at the low end of the
    # ramp (`hil analyze <rig>-calibrate --at 9`: |mu| 1.004 at 0.5 N); these are stable at 1, 5, 9 s
    kp: [20, 20]
    kd: [0.6, 0.2]
    ki: [2, 2]
    derivative_cutoff_rad_s: 80
    tension_floor_n: 0.2               # no tendon commanded below this (stays taut)
    tension_low_n: 0.5                 # ramp range: covers 0.9 ... 8.7 N (pid, psfb runs of the 20 s experiment)
    tension_high_n: 12.0
    max_tension_n: 15.0                # measured tension above this: latch, ramp down
    ramp_time_s: 4.0                   # per leg: 2.9 N/s, slow next to the 330-540 rad/s tendon mode
    cycles: 2
    settle_s: 1.0
    source: chosen (issue 5); schedule 1 + 2*2*4 = 17 s
limits:
  # supervision (hil/supervisor.py, docs/safety.md): beyond these the controller latches a
  # fault, commands zero and disables the amplifiers. The S-type cells read up to 46.7 N;
  # the Ch.5 runs stay within 0.9-8.8 N. A tendon below 0.05 N for 50 ms is slack. The
  # links' trajectories stay within +-0.5 rad; beyond +-3 rad the tendons wrap on the joints.
  tension_max_n: 40.0
  tension_slack_n: 0.05
  slack_s: 0.05
  link_range_rad: [[-3.0, 3.0], [-3.0, 3.0]]
  # an encoder step above this speed in one period is implausible: 5x what a violent
  # closed-loop motion of this rig reached (links ~20 rad/s); the motors' bound is the
  # 16-bit wire's (+-32767 counts per period at 100 Hz)
  max_link_speed_rad_s: 100.0
  max_motor_speed_rad_s: 1000.0
