# Beside ch5-psfb-1link-continuous: Table 5.3 with alpha2 raised from 0.5 to 7
# (alpha2 k = 13.6 > alpha1 = 13), which moves the linearised link loop's eigenvalues
# from +4.04 to -2.40 +- 58.5j 1/s (docs/psfb.md, Sec. 6). Everything else as Table 5.3.
base: ch5-psfb-1link-continuous.yaml
name: ch5-psfb-1link-stable-continuous
gains: {alpha2: 7.0, source: "Table 5.3 with alpha2 = 7 (link-loop stability, docs/psfb.md)"}
continuous: {max_wall_s: 300}
