# True plant of the virtual 2-link / 4-motor tendon rig of the experiments (Okur 2016, Ch.5).
# Only the virtual rig reads this file; controllers have their own estimates.
kind: tendon
name: tendon-2link-4motor
description: Two planar links, four S-type load cells, four brushed DC motors (Fig. 5.1, 5.2b).
links:
  model: planar_two_link
  # Ch.5 gives no link inertias. Table 4.1's values (thesis's own simulation rig of the
  # same size: ~0.2 m aluminium links on 40 mm pulleys; p2 = m2 lc2^2 + I2 ~ 0.15 kg *
  # (0.1 m)^2 + 5e-4 = 0.002-0.003 kg m^2) are used as the true experimental rig values.
  params: {p1: 0.006, p2: 0.003, p3: 0.002, fd1: 0.005, fd2: 0.001}
  initial_q_rad: [0.0, 0.0]            # Sec. 5.1: "Initial positions of the robot links were set to 0 rad"
  source: Table 4.1 (link parameters), Sec. 5.1 (initial positions)
tendons:
  s1_m: 0.02                           # link pulley radius, 40 mm diameter (Sec. 5.1)
  jacobian_pattern: [[1, -1, 1, -1], [0, 0, -1, 1]]   # (5.4): J_j^T = s1 * pattern
  s2_n_per_m: 1550.0                   # (5.1)
  s3_n_per_m3: 1.48e+8                  # (5.1)
  # Not in the thesis: 0.8 mm steel cable over sheaves has internal/contact losses.
  # 3 N s/m is a plausible cable-plus-sheave damping; it gives the motor-tendon mode
  # (~330-540 rad/s) a damping ratio of about 0.1 and is what makes Table 5.1's PID stable.
  damping_n_s_per_m: 3.0
  pretension_n: 1.0                    # set by hand with the tensioners before power-on
  source: Sec. 5.1, (5.1), (5.4); damping chosen (see comment)
actuators:
  pulley_radius_m: 0.02                # 40 mm diameter pulleys on the motors (Sec. 5.1)
  # Not in the thesis: 0.0302 N m/A at 24 V matches a Maxon RE 40 (148877): rotor
  # 142 g cm^2 = 1.42e-5 kg m^2; plus a 40 mm x 10 mm aluminium pulley (~0.7e-5).
  inertia_kg_m2: 2.1e-5
  # Not in the thesis: bearing + brush friction of a RE 40 (no-load current 137 mA) is
  # ~4 mN m; modelled as a smooth Coulomb term plus a small viscous part.
  viscous_nm_s_per_rad: 1.0e-4
  coulomb_nm: 0.004
  coulomb_speed_rad_s: 2.0
  torque_constant_nm_per_a: 0.0302     # Sec. 5.1
  current_limit_a: 11.0                # Sec. 5.1: "about 11 A maximum output current"
  source: Sec. 5.1 (kt, current limit, pulleys); Maxon RE 40 catalogue (inertia, friction)
sensors:
  encoder_cpr: 20000                   # Sec. 5.1, links and motors
  load_cell:
    gain_n_per_code: 0.006             # 13-bit conditioning: -2.4 .. 46.7 N (5 kg S-type cell)
    zero_code: 400
    noise_n: 0.02                      # ~3 codes rms: S-type cell + amplifier at 1 kHz
  seed: 1
  source: Sec. 5.1 (encoders); load-cell range/noise chosen for a 5 kg S-type cell
simulation:
  substeps: 4                          # RK4 steps per control period (250 us at 1 kHz)
