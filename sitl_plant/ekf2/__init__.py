"""A compact stand-in for PX4's EKF2: the state the vehicle's loops and telemetry use.

PX4 controls on EKF2's estimate, made from noisy sensors, not on the true state. This
module estimates attitude, velocity and position from ``sitl_plant.sensors`` (PX4 SIH's
IMU, GPS, barometer and magnetometer) with EKF2's structure and PX4 SIH's EKF2 tuning
(the reference capture's parameters), at a cost of a few float operations per tick.

What it keeps of EKF2:

- a delayed fusion horizon: the filter ("core") runs ``EKF2_DELAY_MAX`` (0.2 s) behind
  the newest IMU sample on buffered IMU data, and a measurement is fused when the core
  reaches its timestamp (GPS samples carry their true time: ``EKF2_GPS_DELAY`` 0, as
  PX4 SIH);
- the output predictor (``output_predictor.cpp``): the published state is the IMU
  integrated up to now, pulled towards the core at the delayed horizon every
  ``EKF2_PREDICT_US`` (10 ms) by EKF2's complementary filter: attitude with the gain
  ``0.5 dt_imu / delay``, velocity and position with ``dt / EKF2_TAU_VEL`` and
  ``dt / EKF2_TAU_POS`` (0.25 s) plus EKF2's small integral terms, the corrections
  applied to the whole output history as EKF2 does;
- strapdown prediction from the bias-corrected IMU (earth rotation removed from the
  gyro, gravity ``CONSTANTS_ONE_G``);
- Kalman fusion with EKF2's noise model: process noise ``(EKF2_ACC_NOISE dt)^2``,
  ``(EKF2_GYR_NOISE dt)^2`` and the bias random walks ``EKF2_ACC_B_NOISE`` /
  ``EKF2_GYR_B_NOISE`` per 10 ms prediction (variance rates ``noise^2 * dt_ekf``);
  GPS position and velocity with EKF2's observation variances, sized on what the
  receiver reports (``max(eph, EKF2_GPS_P_NOISE)``, ``max(sacc, EKF2_GPS_V_NOISE)``, 1.5x
  for down velocity, ``max(epv, 1.5 EKF2_GPS_P_NOISE)`` for GPS height, the reference
  height: ``EKF2_HGT_REF`` GPS); the barometer with ``EKF2_BARO_NOISE`` and its own
  random-walk offset (EKF2's height bias estimator, 0.13 m/s/sqrt(Hz)); the magnetometer
  as a heading with ``EKF2_MAG_NOISE`` over the horizontal field; innovation gates
  ``EKF2_GPS_P_GATE`` / ``EKF2_GPS_V_GATE`` / ``EKF2_BARO_GATE`` 5, ``EKF2_MAG_GATE`` 3;
- EKF2's initial uncertainties (``EKF2_ANGERR_INIT`` 0.1 rad, ``EKF2_GBIAS_INIT`` 0.1
  rad/s, ``EKF2_ABIAS_INIT`` 0.2 m/s^2) after an alignment from the averaged
  accelerometer (tilt) and magnetometer (heading); with GPS aiding, tilt is corrected
  only through GPS velocity and position (EKF2 stops gravity fusion when aided), and a
  horizontal accelerometer bias and a tilt error share the velocity drift as EKF2's
  priors split it.

What it leaves out (documented approximations):

- one 24-state covariance: here the errors are split into four small Kalman filters
  linearised about hover (specific force ``(0, 0, -g)``): north [position, velocity,
  tilt about east, gyro bias about east, accelerometer bias north], east (likewise),
  down [position, velocity, accelerometer bias, baro offset] and heading [yaw, gyro bias
  about down]. Biases are held in the body frame (as EKF2) and corrected through the
  world axes each filter sees; cross-axis couplings (thrust changes, tilted flight,
  yawing while biased) are not in the covariance;
- the covariance is propagated at the fusion events over the elapsed ticks (exactly,
  for this linear model) instead of every 10 ms;
- EKF2's GPS quality checks, fake-position fusion before GPS, zero-velocity updates at
  rest, the inhibition of accelerometer-bias learning (EKF2 learns a bias axis only at
  rest or while that axis carries the specific force), the range finder and terrain estimator (SIH's distance
  sensor is noise-free: the vehicle reads the true height for it), the 3D magnetic
  field states (earth field, magnetometer biases), drag fusion (off in SIH), the yaw
  emergency estimator, resets and covariance limits;
- the local frame keeps the vehicle's true origin (EKF2 takes its first GPS fix as the
  origin, which offsets PX4's local frame from the truth by that fix's error);
- the vertical "alternative" output filter (EKF2 publishes the same vertical velocity).

The output errors (empirical fits to the captures, not EKF2). First the velocity's,
fitted to the hover:

In the reference capture's AUTO.LOITER hover (10.5-22.5 s, a fixed position target)
EKF2's published velocity is not the rate of change of its published position: their
difference (1 s means) is 0.148 / 0.307 / 0.055 m/s RMS (north / east / down); its
horizontal velocity barely correlates with the GPS velocity (-0.14 / +0.05) while its
position's derivative does (0.70 / 0.85); and PX4 holds its own estimate to 0.186 /
0.327 / 0.047 m RMS, what a velocity error b does through PX4's cascade (an offset
b / ``MPC_XY_P`` from the estimate). This filter, on the same sensors, shows 0.04 m/s and
0.05 m. No EKF2 parameter sets that error and its cause is not modelled here, so with a
``seed`` the published velocity carries one drawn from a model (``OutputVelocityError``):
per axis, white noise through two equal first-order lags (``output_vel_err_tau_s``
1.5 s, correlation ``(1 + t / tau) exp(-t / tau)``) of steady-state SD
``output_vel_err_sd_m_s`` 0.16 / 0.32 / 0.03 m/s. Two lags, not one (a first-order
Gauss-Markov error), because the capture's error is slow: 0.03 m/s of it is faster than
its 1 s mean, as this filter's own output, where a first-order error of the same SD and
time constant gives 0.06 / 0.11 m/s (north / east). The position output does not
integrate it (in the capture the position's derivative follows the GPS velocity, the
velocity does not); the filter, its fusion and the output predictor never see it; the
rate loop reads the gyro. It grows only in flight (``in_air``) and fades on the ground,
where EKF2's velocity in the capture is within 0.04 m/s RMS of zero.

Calibrated on the hover, not on any helix figure: in a 60 s AUTO.LOITER hover at 2.5 m
after the takeoff, as the capture's, measured the same way
(``tests/sitl_plant/test_output_velocity_error.py``), seeds 0-11 give a hold error of
0.171 / 0.319 / 0.052 m and a mismatch of 0.164 / 0.307 / 0.055 m/s RMS (each seed
0.68-1.34x of the capture per axis). What it does not reproduce: whether the north / east
split (0.16 / 0.32) belongs to EKF2 on SIH or to the capture's one 12 s window, one
capture cannot tell (the model keeps it in the NED frame); the capture's mismatch stays
correlated longer (0.68 / 0.36 at 1 / 2 s within its window, here 0.57 / 0.15); the
vertical output is rougher here (0.045 m/s faster than 1 s, the capture 0.008, with or
without the error); and the error is coupled to nothing (in the capture it came with a
roll error EKF2 did not see, about 30 mrad in the level hold that followed), so the
attitude estimate stays about 2 mrad from the truth (RMS, hover).

Then the position's, fitted to the flight (``OutputPositionError``): in the helix capture
(``tests/data/px4-sih/px4-sih-helix-estimate-vs-truth.csv``, 100 s in OFFBOARD) EKF2's
position wanders from SIH's truth with a spread of 0.070 / 0.199 / 0.282 m (north /
east / down, std), slowly (the autocorrelation falls to 1/e in 2.9 / 3.2 / 5.9 s),
unexplained by the position, altitude (5-100 m) or velocity; this filter's own spread is
0.053 / 0.054 / 0.071 m. The published position carries white noise through two equal
lags per axis of ``output_pos_err_tau_s`` 1.34 / 1.47 / 2.74 s (the 1/e times over
2.146) and steady-state SD ``output_pos_err_sd_m`` 0.046 / 0.19 / 0.27 m (what the
filter's own spread leaves of the capture's); the published velocity carries its rate
too, so the estimate stays consistent with itself (the hover's velocity-minus-position-
rate signature is unchanged). In the air only, as the velocity's; seed stream 6.

Every step is deterministic given the sensor samples and the seed.

Modules: ``spec`` (``EstimatorSpec``, EKF2's parameters; ``EstimatedState``),
``error_filters`` (the four small error-state Kalman filters), ``output_error``
(``OutputVelocityError``, ``OutputPositionError``), ``estimator`` (``Estimator``: the delayed core, the fusion and
the output predictor).
"""
