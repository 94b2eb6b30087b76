# Ch.6 simulation study, trajectory z_d1 = 0.0122 (1 - e^-t) m (Sec. 6.4), lifted from the
# stop: z_d = z_0 + (0.0122 - z_0)(1 - e^-t) with z_0 the first measured gap.
name: maglev-zd1
kind: maglev
rig: rigs/maglev.yaml
controller_file: controllers/maglev.yaml
controller: maglev-psfb
trajectory:
  kind: zd1
  z_end_m: 0.0122
run:
  duration_s: 20.0
  period_s: 0.001
  pacing: lockstep
  command_delay_periods: 1
  watchdog_s: 0.02                  # 20 periods without a valid command: 0 V
bus:
  interface: auto
