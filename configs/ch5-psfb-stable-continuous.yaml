# Beside ch5-psfb-continuous: Table 5.4 with alpha2 raised from 0.9 to 3.5, the nearest
# change that makes the linearised link loop stable (alpha2 k = 13.65 > alpha1 = 12;
# docs/psfb.md, G.2). Everything else as Table 5.4.
base: ch5-psfb-continuous.yaml
name: ch5-psfb-stable-continuous
gains: {alpha2: 3.5, source: "Table 5.4 with alpha2 = 3.5 (link-loop stability, docs/psfb.md)"}
