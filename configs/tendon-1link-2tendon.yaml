# The 1-link / 2-tendon experiment (Fig. 5.2a), trajectory (5.5).
name: tendon-1link-2tendon
rig: rigs/tendon-1link-2tendon.yaml
controller_file: controllers/tendon-1link-2tendon.yaml
controller: pid
trajectory:
  links:
    - {amplitude_rad: 0.5, omega_rad_s: 1.0, ramp_a: 1.0, ramp_power: 3}   # (5.5)
run: {duration_s: 20.0, period_s: 0.001, pacing: lockstep, command_delay_periods: 1, watchdog_s: 0.05}
bus: {interface: auto}
