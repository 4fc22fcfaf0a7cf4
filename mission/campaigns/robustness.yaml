# The mismatch grid: the vehicle flown differs from the airframe the controller models,
# one property at a time, the FL-MPC against the PX4-style baseline, in lockstep on the
# bundled SITL. helix-sih's airframe (sih-quadx) hovers at 0.49 thrust: mass x0.5..x1.5
# moves the vehicle's hover thrust over 0.25-0.74. The inner-loop time constants are the
# controller's model of the autopilot's lag (0.19 s attitude, 0.06 s rate on sih-quadx)
# scaled x0.5..x2 against the vehicle's unchanged loops.
# vehicle_mismatch is the missions' model mismatch (docs/missions.md, lockstep only).
name: robustness
description: "model mismatch one property at a time: mass, inertia, inner-loop lag, motor lag; FL-MPC and baseline"
mission: helix-sih
timeout_s: 900
fixed:
  flight: lockstep
  land: false  # judged on the flight: no landing after it
grid:
  controller: [flmpc, px4-position]
sweeps:
  - vehicle_mismatch.mass_scale: [0.5, 0.75, 1.0, 1.25, 1.5]
  - vehicle_mismatch.inertia_scale: [0.5, 0.75, 1.5, 2.0]
  - inner_loop.attitude_time_constant_s: [0.095, 0.1425, 0.285, 0.38]
  - inner_loop.rate_time_constant_s: [0.03, 0.045, 0.09, 0.12]
  - vehicle_mismatch.motor_time_constant_scale: [0.5, 1.5, 2.0, 3.0]
