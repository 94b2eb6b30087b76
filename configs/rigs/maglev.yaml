# The 1-DOF hybrid-electromagnet levitation rig of Ch.6 (Fig. 6.1), true parameters.
# Only the virtual rig reads this file; the controller has its own estimates.
kind: maglev
name: maglev-1dof
description: U-type hybrid electromagnet (permanent magnet + coil) holding a 5 kg body (Table 6.1)
mechanics:
  mass_kg: 5.0                      # Table 6.1
  g_m_s2: 9.81
magnet:
  turns: 200                        # N, Table 6.1
  pole_area_m2: 9.0e-4              # S = 9 cm^2, Table 6.1
  pm_equivalent_current_a: 12.5     # I_pm, Table 6.1
  pm_thickness_m: 0.003             # l_pm, Table 6.1
  source: Table 6.1; flux model (6.5)-(6.6) with L, B as its partial derivatives (models/maglev.py)
coil:
  resistance_ohm: 1.6               # R, Table 6.1
stops:
  # where the body rests when not levitated (total gap z = phi + l_pm): phi = 15 mm. Not in
  # the thesis; chosen so that the PM alone (27.6 N at 18 mm) cannot lift the 49 N body and
  # lifting needs i_c = 6.2 A < I_pm (Remark 6.2).
  lower_gap_m: 0.018
initial:
  gap_m: 0.018                      # on the stop
  coil_current_a: 0.0
disturbance:
  # F_d of (6.1), positive downwards; off by default. E.g. {enabled: true, kind: sine,
  # amplitude_n: 2.0, frequency_hz: 0.5, start_s: 8}
  enabled: false
sensors:
  gap:
    # eddy-current gap sensor on phi = z - l_pm: 0.5-20 mm measuring range, 16-bit code of
    # 0.4 um, 1 um RMS noise (typical of a 20 mm eddy-current probe: 0.005 % FS static
    # resolution, a few um dynamic). Chosen, not from the thesis (a simulation study).
    lsb_m: 4.0e-7
    range_m: [0.0005, 0.020]
    noise_m: 1.0e-6
  current:
    # closed-loop Hall sensor (LEM LA 25 class): +-25 A, 1 mA code, 5 mA RMS noise. Chosen.
    lsb_a: 0.001
    range_a: 25.0
    noise_a: 0.005
amplifier:
  # voltage-mode PWM H-bridge on a 48 V supply (what a 1.6 ohm, 7.4 mH coil at <= 20 A
  # needs with margin); set-point code 5 mV. Chosen.
  supply_v: 48.0
  lsb_v: 0.005
simulation:
  substeps: 10                      # RK4 steps per period (0.1 ms at 1 kHz; L/R = 4.6 ms)
  seed: 1
