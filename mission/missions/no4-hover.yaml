# The paper's run No.4 (the helix in its wind, on its airframe), started from a hover: the
# helix is entered over 10 s (ramp_s, as helix-sih) instead of moving at 1.31 m/s while
# the vehicle is still at rest. From the paper's start (no4) over 99 % of any controller's
# whole-run error is that first catch-up, which the airframe's thrust and torque limits
# bound; from a hover the whole-run RMSE measures the tracking in wind. The comparison
# with the PX4-style baseline: flmpc run no4-hover --controller px4-position (README).
name: no4-hover
description: "paper No.4 from a hover: helix entered over 10 s, No.4's wind"
airframe: paper
duration_s: 100.0
trajectory: {kind: helix, ramp_s: 10.0}
wind:
  constant_m_s2: [0.0, -0.08, 0.0]
  sines_x: [[0.03, 0.031415926535897934, 0.0], [0.025, 0.2, 0.0], [0.01, 1.0, 0.0]]
