# Ch.5 reproduction, Sec. 5.4: adaptive PSFB (Table 5.4) on the 2-link / 4-motor rig,
# trajectories (5.5)-(5.6), continuous time.
# hil sim --config ch5-psfb-continuous --continuous --out runs/ch5-psfb
base: tendon-2link-4motor.yaml
name: ch5-psfb-continuous
controller: psfb-thesis
rig_overrides: {tendons: {damping_n_s_per_m: 0.0}, actuators: {coulomb_nm: 0.0}}
run: {duration_s: 20.0}
continuous: {method: DOP853, rtol: 1.0e-6, atol: 1.0e-9, output_step_s: 0.002, divergence_n: 500.0, max_wall_s: 600}
