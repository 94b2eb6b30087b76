# The fault-injection suite's experiment (`hil faults`, docs/safety.md): the Ch.5 rig at
# 100 Hz in real time, PID with soft gains for that rate (Table 5.1's are unstable at 10 ms;
# these leave a 32 rad/s motor mode with zeta 0.14, `hil analyze faults-tendon`),
# a small slow motion (0.02 rad: larger ones let tendon 1 go slack at 100 Hz). 100 Hz gives the supervisor's 2.5-period sensor timeout 25 ms of
# margin against the stalls of a loaded 2-core machine; the amplifiers' command watchdog is
# on time (15 ms since the last valid command, checked every <= 1 ms), not on periods, so
# "amplifiers at zero within 20 ms" of a dead controller holds at any rate.
base: tendon-2link-4motor.yaml
name: faults-tendon
controller: pid
trajectory:
  links:
    - {amplitude_rad: 0.02, omega_rad_s: 1.0, ramp_a: 1.0, ramp_power: 3}
    - {amplitude_rad: 0.02, omega_rad_s: 1.5, ramp_a: 1.0, ramp_power: 3}
run:
  duration_s: 6.0
  period_s: 0.01
  pacing: realtime
  watchdog_s: 0.015                 # + <= 1 ms of check + wake-up: < 20 ms after the last command
  supervision: {timeout_cycles: 2.5, e2e_max_errors: 5, e2e_window_s: 0.1, safe_stop_s: 0.05}
gains:
  kp: [5, 5]
  kd: [0.1, 0.05]
  ki: [0, 0]
  derivative_cutoff_rad_s: 20
  source: soft PID for 100 Hz
