# Tendon-stiffness calibration run on the tendon-2link-6tendon rig (issue 5): the `calibrate` law's
# co-contraction ramps (controllers/calibrate.py), run for its whole schedule (17 s + 0.5 s hold).
# Then: hil calibrate OUT/frames.log --config tendon-2link-6tendon-calibrate --out stiffness.yaml
base: tendon-2link-6tendon.yaml
name: tendon-2link-6tendon-calibrate
controller: calibrate
run: {duration_s: 17.5}
