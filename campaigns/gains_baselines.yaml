# A gains campaign for the three baselines on the polygon, over the field spread of
# robustness.yaml (the same factors and seed: the same draws, k for k), so that "CNGFTSM is the
# best of the four at p95" is against each baseline's best surface, not one picked for it.
# CNGFTSM's own campaign (gains_cngftsm.yaml) flew 3 position surfaces x the first 30 draws;
# each baseline gets the same 30 draws and 4 surfaces: CNGFTSM's three (alpha = lam = 3, the
# baselines' surface until now; alpha 3 / lam 2; alpha 2 / lam 1.5, the polygon's CNGFTSM
# gains) and a stiffer alpha = lam = 4 (the baselines have no disturbance estimate, so a
# stiffer loop is the way they can fight the wind). The surface reaches SM's c, k and SMPID's
# kp, k, ki = 0.04 kp^2 through control/config.baselines_follow_surface; the boundary layer
# stays 0.02 m. Run:
#   nice -n 10 uam-offboard campaign campaigns/gains_baselines.yaml --jobs 2 --out campaign_out/gains_baselines
name: gains_baselines
seed: 20261216                 # the robustness campaign's draws
runs: 30
robustness: false              # the error is the criterion here; the twin would double the CPU
missions: [../missions/polygon_1m8.yaml]
# approach_accel 5.5: these surfaces were flown (and the baselines tuned) with the shaped
# approach braking at 5.5 m/s^2, the default until 2026-12-16; the default is now the
# worst-case rule's 3.5 m/s^2 (docs/control.md), which shapes alpha >= 2.65 inside the 0.5 m
# clamp. Pinned so that each command here flies what docs/campaigns.md reports.
gains_grid:
  - name: ngftsm
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[3.0, 3.0, 3.0]]
      position.lam: [[3.0, 3.0, 3.0], [2.0, 2.0, 2.0]]
  - name: ngftsm
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[2.0, 2.0, 2.0]]
      position.lam: [[1.5, 1.5, 1.5]]
  - name: ngftsm
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[4.0, 4.0, 4.0]]
      position.lam: [[4.0, 4.0, 4.0]]
  - name: sm
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[3.0, 3.0, 3.0]]
      position.lam: [[3.0, 3.0, 3.0], [2.0, 2.0, 2.0]]
  - name: sm
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[2.0, 2.0, 2.0]]
      position.lam: [[1.5, 1.5, 1.5]]
  - name: sm
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[4.0, 4.0, 4.0]]
      position.lam: [[4.0, 4.0, 4.0]]
  - name: smpid
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[3.0, 3.0, 3.0]]
      position.lam: [[3.0, 3.0, 3.0], [2.0, 2.0, 2.0]]
  - name: smpid
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[2.0, 2.0, 2.0]]
      position.lam: [[1.5, 1.5, 1.5]]
  - name: smpid
    base: {position: {boundary_layer: 0.02, approach_accel: 5.5}}
    grid:
      position.alpha: [[4.0, 4.0, 4.0]]
      position.lam: [[4.0, 4.0, 4.0]]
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
