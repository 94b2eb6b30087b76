# Ch.4 reproduction, Sec. 4.2: adaptive PSFB (Table 4.3, zero initial estimates) on the 2-link / 6-tendon model,
# continuous time. hil sim --config ch4-psfb-continuous --continuous --out runs/ch4-psfb
base: tendon-2link-6tendon.yaml
name: ch4-psfb-continuous
controller: psfb-thesis
# the thesis's model (1.2)-(1.4) has neither tendon damping nor Coulomb friction
rig_overrides: {tendons: {damping_n_s_per_m: 0.0}, actuators: {coulomb_nm: 0.0}}
run: {duration_s: 20.0}
# DOP853, not BDF: BDF took ~1.5 us steps here (32 k steps per 50 ms, 0.7 ms of scipy per step),
# DOP853 ~15 us steps at the same tolerances; the loop's fast eta_f-eta_L mode is oscillatory,
# which an implicit method must resolve as well (docs/reproduction.md, "Cost")
continuous: {method: DOP853, rtol: 1.0e-6, atol: 1.0e-8, output_step_s: 0.0005, max_wall_s: 600}
