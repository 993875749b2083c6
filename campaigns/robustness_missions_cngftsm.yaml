# campaigns/robustness.yaml's spread and seed (the same draws, k for k), CNGFTSM alone on the
# paper's three simulated missions (Sec. 5: hover, square, spiral) with three position
# surfaces on every draw (a paired comparison): alpha = lam = 3 (shipped in these missions
# before issue 13's margin fix), alpha 2 / lam 1.5 (the polygon's, missions/polygon_1m8.yaml)
# and alpha 1.5 / lam 1 (a softer candidate). The gains are layered over the mission's own
# (RBF, lead and boundary layer kept). The robustness twin is off (the error and the
# divergence are the criterion). Run:
#   nice -n 5 uam-offboard campaign campaigns/robustness_missions_cngftsm.yaml --jobs 2 --out campaign_out/rob_missions
name: robustness_missions_cngftsm
seed: 20261216
runs: 40
robustness: false
missions: [../missions/hover.yaml, ../missions/square.yaml, ../missions/spiral.yaml]
# approach_accel 5.5: these surfaces were flown (and the baselines tuned) with the shaped
# approach braking at 5.5 m/s^2, the default until 2026-12-16; the default is now the
# worst-case rule's 3.5 m/s^2 (docs/control.md), which shapes alpha >= 2.65 inside the 0.5 m
# clamp. Pinned so that each command here flies what docs/campaigns.md reports.
gains_grid:
  - name: cngftsm
    base: {position: {approach_accel: 5.5}}
    grid:
      position.alpha: [[3.0, 3.0, 3.0]]
      position.lam: [[3.0, 3.0, 3.0]]
  - name: cngftsm
    grid:
      position.alpha: [[2.0, 2.0, 2.0]]
      position.lam: [[1.5, 1.5, 1.5]]
  - name: cngftsm
    grid:
      position.alpha: [[1.5, 1.5, 1.5]]
      position.lam: [[1.0, 1.0, 1.0]]
divergence: {max_error_m: 2.0}
factors:
  # transport between the app and PX4 (companion computer, MAVLink over UDP)
  setpoint_delay_s: {dist: uniform, low: 0.005, high: 0.030}
  telemetry_delay_s: {dist: uniform, low: 0.001, high: 0.008}
  setpoint_jitter_s: {dist: uniform, low: 0.0, high: 0.005}
  setpoint_loss_frac: {dist: uniform, low: 0.0, high: 0.02}
  telemetry_jitter_s: {dist: uniform, low: 0.0, high: 0.003}
  telemetry_loss_frac: {dist: uniform, low: 0.0, high: 0.02}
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
  # half the draws: the wind steps up during the flight as the paper's fan did (calm, gear 1
  # at the sim's 2 m/s from 14 s after lift-off, the drawn speed from 22 s); the others: the
  # drawn speed all along
  wind_schedule: {dist: choice, values: [none, "0:0,14:1,22:2"]}
  wind_direction_deg: {dist: uniform, low: 0.0, high: 360.0}
  gust_sigma_scale: {dist: uniform, low: 0.5, high: 1.5}
  turbulence: {dist: choice, values: [false, true]}
  turbulence_w20_m_s: {dist: uniform, low: 3.0, high: 7.7}
  # where PX4's takeoff ends, relative to the start point (drift in the climb, home offset)
  initial_offset_m: {dist: uniform, low: 0.0, high: 0.3}
  initial_offset_direction_deg: {dist: uniform, low: 0.0, high: 360.0}
  # the sensors: the mission's (indoor_mocap, the paper's lab); gps_outdoor is another cell
  # PX4's attitude and rate loops, as tuned on different airframes
  att_p_scale: {dist: uniform, low: 0.8, high: 1.2}
  rate_p_scale: {dist: uniform, low: 0.8, high: 1.2}
  rate_i_scale: {dist: uniform, low: 0.7, high: 1.3}
  rate_d_scale: {dist: uniform, low: 0.5, high: 1.5}
