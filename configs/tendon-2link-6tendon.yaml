# The Ch.4 simulation setup: 2 links, 6 tendons, trajectory (4.10), links start at 0.5 rad.
name: tendon-2link-6tendon
rig: rigs/tendon-2link-6tendon.yaml
controller_file: controllers/tendon-2link-6tendon.yaml
controller: pid
trajectory:
  links:
    - {amplitude_rad: 0.5, omega_rad_s: 0.5, ramp_a: 0.3, ramp_power: 3}   # (4.10)
    - {amplitude_rad: 0.5, omega_rad_s: 0.5, ramp_a: 0.3, ramp_power: 3}   # (4.10)
run: {duration_s: 20.0, period_s: 0.001, pacing: lockstep, command_delay_periods: 1, watchdog_s: 0.05}
bus: {interface: auto}
