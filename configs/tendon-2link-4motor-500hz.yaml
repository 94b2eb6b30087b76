# The Ch.5 experiment with the controller at 500 Hz (T = 2 ms), psfb placed for that rate
# with `hil analyze tendon-2link-4motor-500hz` (docs/psfb_sampled.md, Sec. 6): a slower, more
# damped set (least damped zeta 0.215 against 0.173 for the 1 kHz set run at 2 ms). Since
# the 1 kHz set's observer went to 3000 rad/s that set is stable at 2 ms too and tracks
# better there (0.052/0.088 deg RMS against 0.089/0.142 with this one).
base: tendon-2link-4motor.yaml
name: tendon-2link-4motor-500hz
controller: psfb
run: {period_s: 0.002, watchdog_s: 0.1}
gains:
  # modal_link_gains(M(q0), [50, 30], 0.7, 100): heavy 30 rad/s, light 50 rad/s, pole 100 rad/s
  alpha1: 21.428571
  alpha2: 9.999
  k: 10
  Ks: [[0.426317, 0.197866], [0.197866, 0.149304]]
  KL: 80
  Kf: 20
  kf1: 3000                  # observer double pole at 1500 rad/s (w_o T = 3)
  kf2: 2.25e+6
  source: 500 Hz set placed with hil analyze (docs/psfb_sampled.md, Sec. 6)
