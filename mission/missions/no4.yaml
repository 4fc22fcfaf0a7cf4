# The paper's run No.4: the helix in wind.
name: no4
description: "paper No.4: helix, dx = 0.03 sin(pi t/100) + 0.025 sin(0.2 t) + 0.01 sin(t), dy = -0.08"
airframe: paper
duration_s: 100.0
trajectory: {kind: helix}
wind:
  constant_m_s2: [0.0, -0.08, 0.0]
  sines_x: [[0.03, 0.031415926535897934, 0.0], [0.025, 0.2, 0.0], [0.01, 1.0, 0.0]]
