# A small lockstep campaign (18 cases, a few minutes on 2 cores): the helix from a hover
# on sih-quadx for 20 s (entered over 5 s) in a constant east wind with gusts of three
# seeds, the FL-MPC against the PX4-style baseline. docs/campaigns.md's figure.
name: wind-sweep
description: "helix-sih 20 s, east wind 0-0.4 m/s^2 with gusts, FL-MPC and baseline"
mission: helix-sih
timeout_s: 300
fixed:
  flight: lockstep
  duration_s: 20.0
  trajectory.ramp_s: 5.0
  wind.gust_sigma_m_s2: [0.05, 0.05, 0.05]
grid:
  controller: [flmpc, px4-position]
  wind.constant_m_s2[0]: [0.0, 0.2, 0.4]
monte_carlo:
  draws: 3
  seed: 5
  dimensions:
    seed: {kind: integers, low: 0, high: 999999}
