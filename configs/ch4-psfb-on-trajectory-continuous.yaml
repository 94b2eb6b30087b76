# Beside ch4-psfb-continuous: the same law and gains (Table 4.3) with the links starting
# on the trajectory (q(0) = q_d(0) = 0) instead of 0.5 rad away. From 0.5 rad the law asks
# for ~1e5 N m in the first milliseconds and the integration needs ~2e4 evaluations per
# millisecond (docs/psfb.md, Sec. 7); this run shows what the law does without that step.
base: ch4-psfb-continuous.yaml
name: ch4-psfb-on-trajectory-continuous
rig_overrides: {links: {initial_q_rad: [0.0, 0.0]}}
