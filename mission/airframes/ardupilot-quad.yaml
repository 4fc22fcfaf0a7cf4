# ArduPilot SITL's built-in `quad` model (`arducopter --model quad`, default copter
# parameters), from tests/data/ardupilot-sitl/README.md (ArduPilot's SIM_Frame and
# SIM_Motor at the measured commit, checked in flight):
# - plus frame (FRAME_TYPE 0), motors 0.35 m from the centre: right and left CCW, front
#   and back CW;
# - 3.0 kg; the model's inertia m/4 (d/2)^2 about x and y, m/2 (d/2)^2 about z (d = 0.35 m);
# - thrust close to linear in throttle (MOT_THST_EXPO linearises it), hover at ~0.365 (the
#   learned MOT_THST_HOVER, 0.364): maximum thrust m g / 0.365 = 80.6 N, 20.15 N a motor;
# - yaw torque a motor 0.05 x 0.35 m x throttle x thrust: at hover throttle 0.0064 N m per
#   N of thrust (the d/b ratio below, exact at hover);
# - motors slew limited (full range in ~7 ms), no first-order lag: 5 ms here;
# - momentum drag ~0.72 N s/m near hover; rotational damping 0.058 / s x the inertia.
# Choosing w_max = 1000 rad/s: b = 20.15 / 1000^2, d = 0.0064 b.
name: ardupilot-quad
mass_kg: 3.0
inertia_kg_m2: [0.0230, 0.0230, 0.0459]
rotor_inertia_kg_m2: 1.0e-5
thrust_coeff_n_s2: 2.015e-5
torque_coeff_n_m_s2: 1.29e-7
rotor_speed_min_rad_s: 0.0
rotor_speed_max_rad_s: 1000.0
motor_time_constant_s: 0.005
drag_n_s_m: 0.72
rotational_damping_n_m_s_rad: 0.0013
rotors:
  - {position_frd_m: [0.0, 0.35, 0.0], spin: 1}    # right, CCW
  - {position_frd_m: [0.0, -0.35, 0.0], spin: 1}   # left, CCW
  - {position_frd_m: [0.35, 0.0, 0.0], spin: -1}   # front, CW
  - {position_frd_m: [-0.35, 0.0, 0.0], spin: -1}  # back, CW
controller:
  mpc: {weight_acceleration: 0.05, weight_jerk: 1.0e-3, weight_snap: 1.0e-5, weight_snap_inner_loop: 3.0e-4,
        weight_snap_rates: 3.0e-3}
