# Ch.4 extended PSFB (Sec. 3.3) with the nonlinear damping its proof needs: Table 4.4's gains plus
# k_n2 = 0.01 in (3.81), K_f = k_f + k_n2 ||Omega_1||_F^2. Table 4.4 prints no k_n2 (= 0), and with
# k_n2 = 0 the continuous loop has an unstable actuator/observer mode at 27-35 Hz wherever every
# tendon is taut (python -m psfb_hil.hil.linearize; docs/psfb_observer.md "Why Table 4.4 limit-cycles").
# hil sim --config ch4-psfb-observer-stable-continuous --continuous --out runs/ch4-psfb-observer-stable
base: ch4-psfb-observer-continuous.yaml
name: ch4-psfb-observer-stable-continuous
gains: {k_n2: 0.01}
