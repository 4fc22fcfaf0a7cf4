# The paper's four runs (No.1-No.4) over 20 seeds of gusty wind and sensor noise, in
# lockstep on the bundled SITL: the vehicle flies on an EKF2-like estimate from PX4 SIH's
# noisy sensors, and gusts (a first-order Gauss-Markov process, 0.05 m/s^2 per axis) are
# added to each run's own wind. Each draw's seed seeds both the noise and the gusts.
name: paper
description: "No.1-No.4 over 20 seeds of gusts and sensor noise"
mission: no1
timeout_s: 900
fixed:
  flight: lockstep
  land: false  # judged on the flight: no landing after it
  sensor_noise: true
  wind.gust_sigma_m_s2: [0.05, 0.05, 0.05]
grid:
  mission: [no1, no2, no3, no4]
monte_carlo:
  draws: 20
  seed: 2021
  dimensions:
    seed: {kind: integers, low: 0, high: 999999}
