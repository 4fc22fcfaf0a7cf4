# A step test on the realistic airframe: a smooth 2 m transfer along each axis, then hold.
name: step
description: "minimum-snap transfer to (2, 2, 2) m in 4 s, then hold, on sih-quadx"
airframe: sih-quadx
duration_s: 20.0
start: {takeoff_altitude_m: 5.0}
trajectory: {kind: waypoint, target_m: [2.0, 2.0, 2.0], smooth: true, transfer_s: 4.0}
