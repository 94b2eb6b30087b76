# The Ch.5 experiment: 2 links, 4 tendons/motors, trajectories (5.5)-(5.6), 20 s.
name: tendon-2link-4motor
kind: tendon
rig: rigs/tendon-2link-4motor.yaml
controller_file: controllers/tendon-2link-4motor.yaml
controller: pid
trajectory:
  links:
    - {amplitude_rad: 0.5, omega_rad_s: 1.0, ramp_a: 1.0, ramp_power: 3}   # (5.5)
    - {amplitude_rad: 0.5, omega_rad_s: 1.5, ramp_a: 1.0, ramp_power: 3}   # (5.6)
run:
  duration_s: 20.0
  period_s: 0.001                      # 1 kHz
  pacing: lockstep
  command_delay_periods: 1
  watchdog_s: 0.05
bus:
  interface: auto                      # socketcan vcan0 if present, else a loopback hub
