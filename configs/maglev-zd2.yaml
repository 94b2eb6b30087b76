# Ch.6 simulation study, trajectory z_d2 = (0.0122 + 0.001 sin 0.3t)(1 - e^-t) m (Sec. 6.4),
# lifted from the stop (see maglev-zd1.yaml).
base: maglev-zd1.yaml
name: maglev-zd2
trajectory:
  kind: zd2
  z_end_m: 0.0122
  amplitude_m: 0.001
  omega_rad_s: 0.3
