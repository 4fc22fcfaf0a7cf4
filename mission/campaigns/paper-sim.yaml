# The paper campaign in process (flmpc sim): No.1-No.4 over the same 20 draws of the gusts'
# seed, on the true state (the paper's assumption; sensor noise is the SITL vehicle's, so
# lockstep only: the campaign paper). Gusts (a first-order Gauss-Markov process, 0.05
# m/s^2 per axis) on top of each run's own wind.
name: paper-sim
description: "No.1-No.4 over 20 seeds of gusts, in process on the true state"
mission: no1
timeout_s: 900
fixed:
  flight: sim
  wind.gust_sigma_m_s2: [0.05, 0.05, 0.05]
grid:
  mission: [no1, no2, no3, no4]
monte_carlo:
  draws: 20
  seed: 2021
  dimensions:
    seed: {kind: integers, low: 0, high: 999999}
