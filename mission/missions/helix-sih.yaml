# The paper's helix, from a hover, on PX4's SIH quadrotor: ready to fly against PX4's own
# SIH simulator with `flmpc offboard` (or the bundled SITL with `flmpc run helix-sih`).
name: helix-sih
description: "paper helix from a hover (10 s ramp), on sih-quadx"
airframe: sih-quadx
duration_s: 100.0
start: {airborne: false, takeoff_altitude_m: 5.0}
trajectory: {kind: helix, ramp_s: 10.0}
