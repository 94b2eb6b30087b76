# Ch.5 reproduction, Sec. 5.4: adaptive PSFB (Table 5.3) on the 1-link / 2-tendon rig.
# hil sim --config ch5-psfb-1link-continuous --continuous --out runs/ch5-psfb-1link
base: tendon-1link-2tendon.yaml
name: ch5-psfb-1link-continuous
controller: psfb-thesis
rig_overrides: {tendons: {damping_n_s_per_m: 0.0}, actuators: {coulomb_nm: 0.0}}
run: {duration_s: 20.0}
continuous: {method: DOP853, rtol: 1.0e-6, atol: 1.0e-9, output_step_s: 0.002, divergence_n: 500.0, max_wall_s: 600}
