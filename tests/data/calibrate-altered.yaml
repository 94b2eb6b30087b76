# Calibration test rig (issue 5): the 2-link/4-motor calibration run on a virtual rig whose
# tendons differ from the thesis's (5.1) by tens of percent, differently per tendon. The
# controller file still says s2 = 1550, s3 = 1.48e8; `hil calibrate` must find these.
base: ../../configs/tendon-2link-4motor-calibrate.yaml
name: calibrate-altered
rig_overrides:
  tendons:
    s2_n_per_m: [1937.5, 1240.0, 1705.0, 1085.0]        # 1550 x [1.25, 0.8, 1.1, 0.7]
    s3_n_per_m3: [1.11e+8, 1.924e+8, 0.888e+8, 1.776e+8]  # 1.48e8 x [0.75, 1.3, 0.6, 1.2]
