# A figure eight at 2 m/s peak speed on the realistic airframe (PX4's SIH quadrotor,
# with its motor lag and drag), started from rest.
name: figure-eight
description: "figure eight, 3 m amplitude, 2 m/s peak speed, on sih-quadx"
airframe: sih-quadx
duration_s: 60.0
start: {takeoff_altitude_m: 5.0}
trajectory: {kind: figure-eight, amplitude_m: 3.0, peak_speed_m_s: 2.0, ramp_s: 5.0}
