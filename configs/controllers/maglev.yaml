# The maglev controller's knowledge (Ch.6): constant estimates only. The plant's L(z) and
# B(z, i) vary with gap and current; the controller uses their values at reference_gap_m
# with i = I_pm (Fig. 6.6 shows both).
model:
  mass_kg: 5.0                      # m^ -> M^ = m^ / (N^2 mu0 S) (6.8)
  turns: 200
  pole_area_m2: 9.0e-4
  pm_equivalent_current_a: 12.5
  pm_thickness_m: 0.003             # turns the gap sensor's phi into z (6.2)
  resistance_ohm: 1.6               # R^
  reference_gap_m: 0.0122           # L^ = L(0.0122) = 7.42 mH, B^ = B(0.0122, I_pm) = -7.60 V s/m
  g_m_s2: 9.81
  source: Table 6.1
hardware:
  gap_lsb_m: 4.0e-7                 # the gap sensor's data sheet
  current_lsb_a: 0.001
  supply_v: 48.0
  voltage_lsb_v: 0.005
laws:
  maglev-psfb:
    # Sec. 6.4 prints k = 3.1, K_s = 8, K_u = 1.5, a1 = 2, a2 = 0.43, a3 = 0.05. In SI units
    # (M = 1.1e5 kg/(H m)) k = 3.1 leaves the loop without stiffness and the body is never
    # lifted; k sized as (6.30) asks (k m2 = 1 + k_n1 (rho1^2 + rho2^2 + rho3^2), rho1 = m2
    # max(a1, a2): k_n1 = 0.02 gives k ~ 2e4) with the printed K_s, a1 tracks, but with a
    # static stiffness of only c K_s k a1/a2 = 34 N/m. K_s and a1 are raised so that the
    # closed loop is about m s^2 + D s + P with D = c K_s k/a2 = 210 N s/m, P = a1 D = 8400 N/m at
    # 1 kHz (docs/maglev.md "Gains"); k, K_u, a2, a3 are the printed/sized values.
    k: 2.0e4
    K_s: 100.0
    K_u: 1.5
    alpha_1: 40.0
    alpha_2: 0.43
    alpha_3: 0.05
    ic_limit_fraction: 0.95         # |i_c| <= 0.95 I_pm in the law (Remark 6.2)
limits:
  # the gap z (= phi + l_pm) the controller accepts: from 0.5 mm before the pole faces to
  # 1 mm beyond the lower stop (18 mm); the gap sensor's own range flag trips it as well.
  gap_range_m: [[0.0035, 0.019]]
  max_gap_speed_m_s: 2.0            # a gap-code step above this in one period is implausible
