# The figure eight of `figure-eight` (3 m, 2 m/s) on ArduPilot SITL's built-in quad (airframe
# ardupilot-quad): flmpc offboard --connect tcp://127.0.0.1:5760 --set-guid-options
# figure-eight-ardupilot (docs/ardupilot.md), or the bundled SITL: flmpc run figure-eight-ardupilot.
name: figure-eight-ardupilot
description: "figure eight, 3 m amplitude, 2 m/s peak speed, on ArduPilot SITL's quad"
airframe: ardupilot-quad
duration_s: 60.0
connect: tcp://127.0.0.1:5760
start: {takeoff_altitude_m: 5.0}
trajectory: {kind: figure-eight, amplitude_m: 3.0, peak_speed_m_s: 2.0, ramp_s: 5.0}
