# A tiny campaign for the tests: a short hover, two controllers, a few factors.
name: smoke
seed: 7
runs: 4
missions: [missions/hover_short.yaml]
controllers: [cngftsm, sm]
factors:
  setpoint_delay_s: {dist: uniform, low: 0.005, high: 0.02}
  arm_servo_lag_s: {dist: lognormal, median: 0.17, sigma: 0.3, low: 0.05, high: 0.5}
  wind_gear: {dist: choice, values: [0, 1]}
  body_mass_scale: {dist: normal, mean: 1.0, std: 0.03, low: 0.9, high: 1.1}
