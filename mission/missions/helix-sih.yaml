# The paper's helix, from a hover, on PX4's SIH quadrotor: ready to fly against PX4's own
# SIH simulator with `flmpc offboard` (or the bundled SITL with `flmpc run helix-sih`).
# PX4 flies on EKF2's estimate from noisy sensors; for the bundled SITL to do the same
# (PX4 SIH's sensor noise plus an accelerometer bias that makes an EKF2-like estimator err
# as EKF2 does on SIH in flight): flmpc run helix-sih --sensor-noise (docs/sitl-vehicle.md,
# "Sensor noise and the estimator"). The baseline (--controller px4-position) then
# measures 0.308 m against its estimate, 0.599 m against the truth (0.137 m on the true
# state; real PX4 SIH: 0.47 m against its estimate); the FL-MPC 0.359 m against the
# truth, 0.050 m against its estimate (0.0012 m on the true state; real PX4 SIH 0.49-0.57 m
# against the truth), with sih-quadx's controller section (attitude setpoints, body rates
# ignored as flmpc sends them to PX4).
name: helix-sih
description: "paper helix from a hover (10 s ramp), on sih-quadx"
airframe: sih-quadx
duration_s: 100.0
start: {takeoff_altitude_m: 5.0}
trajectory: {kind: helix, ramp_s: 10.0}
