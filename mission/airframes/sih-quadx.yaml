# PX4 SIH quadrotor (airframe 10040), from tests/data/px4-sih/px4-params.json:
# SIH_MASS 1.0, SIH_IXX/IYY 0.025, SIH_IZZ 0.03, SIH_L_ROLL/L_PITCH 0.2 m,
# SIH_T_MAX 5 N and SIH_Q_MAX 0.1 N m per rotor, SIH_T_TAU 0.05 s, SIH_KDV 1.0,
# SIH_KDW 0.025. Rotor order, positions and spins as PX4's CA_ROTOR0..3 (KM > 0: spin +1).
name: sih-quadx
mass_kg: 1.0
inertia_kg_m2: [0.025, 0.025, 0.03]
# SIH has no gyroscopic rotor term; 1e-5 kg m^2 is about a 5-inch propeller with its
# motor bell (10 g at 6 cm), small enough not to matter.
rotor_inertia_kg_m2: 1.0e-5
# SIH specifies thrust, not speed: choosing w_max = 1000 rad/s gives
# b = T_MAX / w_max^2 = 5e-6 N s^2 and d = Q_MAX / w_max^2 = 1e-7 N m s^2.
thrust_coeff_n_s2: 5.0e-6
torque_coeff_n_m_s2: 1.0e-7
rotor_speed_min_rad_s: 0.0
rotor_speed_max_rad_s: 1000.0
# SIH lags the normalised thrust; here the lag is on rotor speed (same time constant).
motor_time_constant_s: 0.05
drag_n_s_m: 1.0
rotational_damping_n_m_s_rad: 0.025
rotors:
  - {position_frd_m: [0.2, 0.2, 0.0], spin: 1}     # 0: front-right
  - {position_frd_m: [-0.2, -0.2, 0.0], spin: 1}   # 1: rear-left
  - {position_frd_m: [0.2, -0.2, 0.0], spin: -1}   # 2: front-left
  - {position_frd_m: [-0.2, 0.2, 0.0], spin: -1}   # 3: rear-right
# PX4 SIH's sensor noise and an EKF2-like estimator for the loops and the telemetry (off
# by default, docs/sitl-vehicle.md): uncomment, or `flmpc sitl --sensor-noise`.
# autopilot_params: {SIM_SENS_NOISE: 1}
# The controller's starting point on this airframe (a mission's own `controller:` keys
# override these one by one). Its torque authority (50 rad/s^2 of roll acceleration at
# hover, against 2.8 on the paper airframe) lets the plan use acceleration, jerk and snap
# far more freely than the defaults, which are set for the paper airframe's No.1 and No.2
# steps. Measured with `flmpc run MISSION --json` (whole-run 3D RMSE, attitude mode;
# defaults -> these): figure-eight 0.0109 -> 0.0025 m, step 0.0116 -> 0.0044 m, helix-sih
# 0.0016 -> 0.0006 m; with --sensor-noise 0.309 -> 0.224, 0.248 -> 0.190, 0.290 -> 0.215 m;
# torque and rates modes alike (docs/controller-parameters.md); measured before the SITL
# read setpoints as PX4 and its estimate carried the position error (Dec 2026; helix-sih
# now 0.0012 m, with --sensor-noise 0.335 m, these weights). Measured on the bundled
# SITL, not on PX4's own SIH: `flmpc offboard` there inherits them too.
# weight_snap_rates (x and y through a rate loop), and weight_snap_vertical (the z chain's
# through an inner loop once the hover thrust estimate has settled): the motor lag grid
# (docs/controller-parameters.md, "Model mismatch"; helix-sih now 0.00068 / 0.00048 m in
# attitude / rates setpoints).
controller:
  mpc: {weight_acceleration: 0.05, weight_jerk: 1.0e-3, weight_snap: 1.0e-5, weight_snap_inner_loop: 3.0e-4,
        weight_snap_rates: 3.0e-3, weight_snap_vertical: 1.0e-6}
