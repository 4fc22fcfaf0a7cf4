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

Its errors against the truth. On SIH's white sensor noise alone this filter's estimate
stays within 0.053 / 0.054 / 0.071 m (position std, north / east / down) and 0.03 m/s of
the truth in the helix, where PX4 SIH's EKF2 wanders 0.070 / 0.199 / 0.282 m and 0.089 /
0.288 / 0.159 m/s (``tests/data/px4-sih/px4-sih-helix-estimate-vs-truth.csv``), its
velocity mostly not its position's rate (the reference capture's hover shows the same).
The estimate is not given that error after the fact: the vehicle's accelerometer carries
a slow bias (``sitl_plant.sensors``, "The accelerometer bias"), faster than EKF2's bias
random walk lets it follow, and the error arises from this filter's own fusion with
EKF2's gains: part of the bias is taken for a tilt, part becomes a velocity error the GPS
velocity corrects slowly while the GPS position holds the position. Fitted: the bias's
three SDs to the flight's spread. Not fitted, and as the capture's: the correlation times
(position 1/e at 2.3-3.5 / 2.8-3.5 / 4-7 s, the capture 2.9 / 3.2 / 5.9 s) and the
velocity-not-position-rate signature. Measured in ``tests/sitl_plant/
test_baseline_on_estimate.py`` (the helix) and ``test_estimate_in_hover.py`` (the hover).

Every step is deterministic given the sensor samples.

Modules: ``spec`` (``EstimatorSpec``, EKF2's parameters; ``EstimatedState``),
``error_filters`` (the four small error-state Kalman filters), ``estimator``
(``Estimator``: the delayed core, the fusion and the output predictor).
"""
