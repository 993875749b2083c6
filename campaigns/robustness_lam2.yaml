# The candidate from campaigns/gains_cngftsm.yaml (CNGFTSM alpha 3, lam 2 instead of the
# shipped lam 3) over the full robustness campaign: the same seed and factors, so the same
# 250 draws as robustness.yaml's CNGFTSM column (a paired comparison). Run:
#   nice -n 10 uam-offboard campaign campaigns/robustness_lam2.yaml --out campaign_out/lam2
name: robustness_lam2
seed: 20261216
runs: 250
missions: [../missions/polygon_1m8.yaml]
gains_grid:
  - name: cngftsm
    base: mission
    grid:
      position.lam: [[2.0, 2.0, 2.0]]
factors:
  # transport between the app and PX4 (companion computer, MAVLink over UDP)
  setpoint_delay_s: {dist: uniform, low: 0.005, high: 0.030}
  telemetry_delay_s: {dist: uniform, low: 0.001, high: 0.008}
  # model error: what the controller assumes vs the airframe
  body_mass_scale: {dist: normal, mean: 1.0, std: 0.03, low: 0.92, high: 1.08}
  link_mass_scale: {dist: normal, mean: 1.0, std: 0.05, low: 0.85, high: 1.15}
  link_length_scale: {dist: normal, mean: 1.0, std: 0.02, low: 0.95, high: 1.05}
  inertia_scale: {dist: normal, mean: 1.0, std: 0.10, low: 0.70, high: 1.30}
  hover_thrust_error_frac: {dist: uniform, low: -0.10, high: 0.10}
  motor_time_constant_s: {dist: uniform, low: 0.020, high: 0.060}
  # the arm's servos
  arm_servo_lag_s: {dist: lognormal, median: 0.17, sigma: 0.35, low: 0.05, high: 0.50}
  # wind: calm to a gentle breeze, any direction, gusts and Dryden turbulence
  wind_speed_m_s: {dist: uniform, low: 0.0, high: 5.0}
  wind_direction_deg: {dist: uniform, low: 0.0, high: 360.0}
  gust_sigma_scale: {dist: uniform, low: 0.5, high: 1.5}
  turbulence: {dist: choice, values: [false, true]}
  turbulence_w20_m_s: {dist: uniform, low: 3.0, high: 7.7}
  # PX4's attitude and rate loops, as tuned on different airframes
  att_p_scale: {dist: uniform, low: 0.8, high: 1.2}
  rate_p_scale: {dist: uniform, low: 0.8, high: 1.2}
  rate_i_scale: {dist: uniform, low: 0.7, high: 1.3}
  rate_d_scale: {dist: uniform, low: 0.5, high: 1.5}
