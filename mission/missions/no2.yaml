# The paper's run No.2: the same step in a wind made of three sines along x.
name: no2
description: "paper No.2: waypoint (6, 8, 10) m, dx = 0.15 sin(pi t/100) + 0.1 sin(0.2 t) + 0.03 sin(t)"
airframe: paper
duration_s: 100.0
trajectory: {kind: waypoint, target_m: [6.0, 8.0, 10.0], yaw_deg: 0.0}
wind:
  sines_x: [[0.15, 0.031415926535897934, 0.0], [0.1, 0.2, 0.0], [0.03, 1.0, 0.0]]
