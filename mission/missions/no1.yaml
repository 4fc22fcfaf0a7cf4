# The paper's run No.1: a step to the waypoint (6, 8, 10) m in constant wind.
name: no1
description: "paper No.1: waypoint (6, 8, 10) m, constant wind (0.12, -0.08, 0.05) m/s^2"
airframe: paper
duration_s: 100.0
trajectory: {kind: waypoint, target_m: [6.0, 8.0, 10.0], yaw_deg: 0.0}
wind:
  constant_m_s2: [0.12, -0.08, 0.05]
