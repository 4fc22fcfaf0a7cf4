# The paper's quadrotor (section IV), X frame, in the SITL's body FRD.
# The paper's rotor matrix (7) is written in its z-up FLU body frame:
#   U1 = b sum w^2
#   U2 (roll)        = (sqrt2/2) l b (w1^2 - w2^2 - w3^2 + w4^2)
#   U3 (pitch, FLU)  = (sqrt2/2) l b (w1^2 + w2^2 - w3^2 - w4^2)
#   U4 (yaw, up)     = d (w1^2 - w2^2 + w3^2 - w4^2)
# With a = l sqrt2/2 = 0.1767767 m that is, in FLU, r1 (-a, +a), r2 (-a, -a),
# r3 (+a, -a), r4 (+a, +a); below in FRD (y negated). Rotors 1 and 3 spin clockwise.
name: paper
mass_kg: 2.0
inertia_kg_m2: [1.25, 1.25, 2.5]
rotor_inertia_kg_m2: 5.0e-5
thrust_coeff_n_s2: 2.5e-5
torque_coeff_n_m_s2: 0.5e-6
# The paper gives no speed range. 0..800 rad/s: max thrust 4 * b * 800^2 = 64 N,
# 3.26 x the 19.62 N weight (hover at 443 rad/s, 55 % of the range), a typical
# thrust-to-weight ratio that leaves torque authority around hover.
rotor_speed_min_rad_s: 0.0
rotor_speed_max_rad_s: 800.0
motor_time_constant_s: 0.0   # the paper models no motor lag
drag_n_s_m: 0.0              # ... and no aerodynamic drag
rotational_damping_n_m_s_rad: 0.0
rotors:
  - {position_frd_m: [-0.17677669529663687, -0.17677669529663687, 0.0], spin: -1}  # 1: rear-left
  - {position_frd_m: [-0.17677669529663687, 0.17677669529663687, 0.0], spin: 1}    # 2: rear-right
  - {position_frd_m: [0.17677669529663687, 0.17677669529663687, 0.0], spin: -1}    # 3: front-right
  - {position_frd_m: [0.17677669529663687, -0.17677669529663687, 0.0], spin: 1}    # 4: front-left
# The SITL's PX4-style inner loop, tuned for this airframe: its inertia (1.25 kg m^2) is
# 50 times PX4's SIH quadrotor's while its torque is only twice as large, so PX4's default
# rate gains would leave it with a 2 s attitude response. Ten times the default rate gains
# give a 10 deg attitude step 90 % at 0.49 s (PX4 SIH: 0.43 s) without overshoot.
autopilot_params:
  MC_ROLLRATE_P: 1.5
  MC_ROLLRATE_I: 2.0
  MC_ROLLRATE_D: 0.03
  MC_PITCHRATE_P: 1.5
  MC_PITCHRATE_I: 2.0
  MC_PITCHRATE_D: 0.03
  MC_YAWRATE_P: 2.0
  MC_YAWRATE_I: 1.0
# The lag of the SITL's inner loop with the gains above, fitted by `flmpc identify
# --airframe paper` on `flmpc sitl --airframe paper --lockstep` (10 deg attitude steps:
# tau 0.18 s + 0.13 s delay; 60 deg/s rate steps: 0.25 s + 0.02 s). The mission default
# (PX4 SIH's 0.19 / 0.06 s) is wrong here: rates setpoints diverge with it (the tracking
# guard ends the helix at 1.0 m RMSE); with these the helix tracks to 0.025 m in attitude
# and rates modes alike (0.028 m in attitude with the default). Missions override them
# with their own inner_loop: keys or inner_loop_file. These describe the bundled SITL's
# loop: `flmpc offboard` on another vehicle with this airframe inherits them too, so
# identify that vehicle (`flmpc identify`) and pass its file.
inner_loop: {attitude_time_constant_s: 0.311, rate_time_constant_s: 0.271}
# On an estimate (`--sensor-noise`) the law's velocity comes from the velocity estimate
# above 2 rad/s, not 4 (the default, set on sih-quadx's helix): through this airframe's
# slow inner loop and its 6.8 m/s^4 snap bound, the estimated position's rate of change
# between 2 and 4 rad/s held the plan's x snap at its bound in 95 % of No.2's hover steps,
# and the x chain grew into the tracking guard (2 of the paper campaign's first 10 No.2
# cases; docs/results.md, "No.2's hover on a noisy estimate"). A velocity consistent with
# the position passes the filter unchanged: the clean flights do not move.
# On an estimate every chain's snap weight is 3e-2 (not 1e-3) while the estimate measures
# noisy (the residual of its position against its velocity, offboard.estimate_noise: 1e-6 m
# on a true state, 4e-3 m on the SITL's noisy estimate): through this slow loop the clean
# law's gain (2 m/s^4 of snap for 5 mm of error) held the plan's x and y snap on its bound
# on the estimate's noise, and 3 of the paper campaign's 20 No.3 cases and 5 of No.4's grew
# into the tracking guard within 10 s; with 3e-2 all 40 fly their 100 s (docs/results.md,
# "No.3 / No.4 on a noisy estimate"). On a true state nothing changes.
controller:
  state_filter: {velocity_bandwidth_rad_s: 2.0}
  mpc: {weight_snap_noisy_estimate: 0.03}
