# Beside ch4-psfb-observer-continuous: the same law and gains (Table 4.4) with the links starting
# on the trajectory (q(0) = q_d(0) = 0), every tendon taut. The frozen-time linearisation along
# this run (python -m psfb_hil.hil.linearize --config ch4-psfb-observer-on-trajectory-continuous) has one
# unstable pair, Re 27 1/s at 24 Hz, at every instant: the oscillation grows from the solver's
# round-off with no slack tendon and no start-up step (docs/psfb_observer.md, "Why Table 4.4
# limit-cycles").
base: ch4-psfb-observer-continuous.yaml
name: ch4-psfb-observer-on-trajectory-continuous
rig_overrides: {links: {initial_q_rad: [0.0, 0.0]}}
