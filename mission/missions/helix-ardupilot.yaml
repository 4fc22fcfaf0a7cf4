# The paper's helix from a hover on ArduPilot SITL's built-in quad (`arducopter --model
# quad`: 3 kg, plus frame; airframe ardupilot-quad), ready for `flmpc offboard` against it:
#   flmpc offboard --connect tcp://127.0.0.1:5760 --set-guid-options helix-ardupilot
# (docs/ardupilot.md). The bundled SITL flies it too: flmpc run helix-ardupilot.
name: helix-ardupilot
description: "paper helix from a hover (10 s ramp), on ArduPilot SITL's quad"
airframe: ardupilot-quad
duration_s: 100.0
connect: tcp://127.0.0.1:5760
start: {takeoff_altitude_m: 5.0}
trajectory: {kind: helix, ramp_s: 10.0}
