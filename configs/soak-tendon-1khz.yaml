# The soak profile (`python benchmarks/soak.py`, its default --config; docs/safety.md §5b):
# the thesis's 2-link/4-motor experiment at 1 kHz, psfb, real time, with the controller's
# sensor timeout at 20 cycles (20 ms) instead of the base's 3. A departure for the soak only:
# the soak measures endurance (frames lost, deadline misses, memory growth, log size over
# 10 min), not the safety bounds, and with 3 ms a single 3-9 ms stall of this VM ends the run
# within seconds (2.0 s and 14 s in docs/safety.md §5b). The rig's watchdog stays the base's
# 50 ms. The safety bounds are measured by `hil faults` (configs/faults-tendon-1khz.yaml).
base: tendon-2link-4motor.yaml
name: soak-tendon-1khz
run:
  supervision: {timeout_cycles: 20}
