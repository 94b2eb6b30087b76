# Tendon-stiffness calibration run on the tendon-1link-2tendon rig (issue 5): the `calibrate` law's
# co-contraction ramps (controllers/calibrate.py), run for its whole schedule (17 s + 0.5 s hold).
# Then: hil calibrate OUT/frames.log --config tendon-1link-2tendon-calibrate --out stiffness.yaml
base: tendon-1link-2tendon.yaml
name: tendon-1link-2tendon-calibrate
controller: calibrate
run: {duration_s: 17.5}
