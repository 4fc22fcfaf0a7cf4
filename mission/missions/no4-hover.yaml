# The paper's run No.4 (the helix in its wind, on its airframe), started from a hover: the
# helix is entered over 10 s (ramp_s, as helix-sih) instead of moving at 1.35 m/s while
# the vehicle is still at rest. From the paper's start (no4) the first catch-up is 99.9 %
# of the FL-MPC's whole-run mean square error (81 % of the baseline's), bounded below by
# the controller's thrust and torque bounds; from a hover the whole-run RMSE measures the
# tracking in wind. The comparison with the PX4-style baseline: flmpc run no4-hover
# --controller px4-position (README, bench/compare_baseline.py).
name: no4-hover
description: "paper No.4 from a hover: helix entered over 10 s, No.4's wind"
airframe: paper
duration_s: 100.0
trajectory: {kind: helix, ramp_s: 10.0}
wind:
  constant_m_s2: [0.0, -0.08, 0.0]
  sines_x: [[0.03, 0.031415926535897934, 0.0], [0.025, 0.2, 0.0], [0.01, 1.0, 0.0]]
