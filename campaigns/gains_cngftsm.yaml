# A gains grid: CNGFTSM's position gains around the shipped ones (alpha = lam = 3), flown
# over the same field spread as robustness.yaml (a few factors), 3 x 3 gain sets. This is
# the campaign form of tools/tune_offline.py. Run:
#   nice -n 10 uam-offboard campaign campaigns/gains_cngftsm.yaml --runs 20
name: gains_cngftsm
seed: 5
runs: 20
missions: [../missions/polygon_1m8.yaml]
gains_grid:
  - name: cngftsm
    base: mission              # layered over the mission's gains
    grid:
      position.alpha: [[2.0, 2.0, 2.0], [3.0, 3.0, 3.0], [4.0, 4.0, 4.0]]
      position.lam: [[2.0, 2.0, 2.0], [3.0, 3.0, 3.0], [4.0, 4.0, 4.0]]
factors:
  setpoint_delay_s: {dist: uniform, low: 0.005, high: 0.030}
  arm_servo_lag_s: {dist: lognormal, median: 0.17, sigma: 0.35, low: 0.05, high: 0.50}
  hover_thrust_error_frac: {dist: uniform, low: -0.10, high: 0.10}
  wind_speed_m_s: {dist: uniform, low: 0.0, high: 5.0}
  wind_direction_deg: {dist: uniform, low: 0.0, high: 360.0}
