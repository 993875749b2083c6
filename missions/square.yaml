# Paper Section 5.2 "Square trajectory", Eq. (41): piecewise-constant set-points (m)
#   (0,0,0) t <= 5 | (0,0,5) 5 < t <= 10 | (0,5,5) 10 < t <= 15 | (5,5,5) 15 < t <= 20
#   (5,0,5) 20 < t <= 25 | (0,0,5) 25 < t <= 30
# (the paper prints the last interval as "20 < t <= 30"; read here as 25 < t <= 30).
#
# The paper commands true 5 m steps. A real, underactuated vehicle flying through PX4 attitude
# setpoints cannot follow a 5 m step, so each step is SMOOTHED here: at each step time the
# set-point moves to the next corner along a minimum-jerk path taking smoothing_s = 4 s
# (peak speed 1.875 * 5 / 4 = 2.34 m/s, peak acceleration 5.77 * 5 / 16 = 1.80 m/s^2, about
# 10 deg of tilt), then holds for the remaining 1 s. Set smoothing_s: 0 for the paper's steps
# (check then lists the jumps: not flyable).
#
# Positions are relative to the start point, 2 m above home, so the square spans 2..7 m up.
name: square
description: "Paper Sec. 5.2 / Eq. (41): 5 m square of set-points, steps smoothed over 4 s"

takeoff:
  altitude_m: 2.0

segments:
  - type: steps
    setpoints_m:
      - [0.0, 0.0, 0.0]
      - [0.0, 0.0, 5.0]
      - [0.0, 5.0, 5.0]
      - [5.0, 5.0, 5.0]
      - [5.0, 0.0, 5.0]
      - [0.0, 0.0, 5.0]
    durations_s: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
    smoothing_s: 4.0

arm:
  profile: paper_swing

controller:
  name: cngftsm
  gains:                     # tuned in the sim for PX4's slower attitude loop (docs/flying.md)
    # alpha 2.5, lam 1.75 (was 3, 3): with alpha = lam = 3 PX4's attitude-loop lag over the
    # field spread drove a limit cycle into the speed rule in 17 of 40 draws, 0 of 40 now
    # (as with the polygon's alpha 2 / lam 1.5, which costs 8 mm more median error)
    # (campaigns/robustness_missions_cngftsm*.yaml; docs/campaigns.md "Results" 4)
    position: {alpha: [2.5, 2.5, 2.5], lam: [1.75, 1.75, 1.75], boundary_layer: 0.02}
    rbf_position: {delta: 0.3, width: 2.0}
  handover: estimate         # preload the RBF with the wind PX4's hold is fighting
  attitude_lead_s: 0.1       # lead for PX4's attitude-loop lag (the sim's; docs/flying.md)

loop_rate_hz: 100

safety:
  geofence: {shape: cylinder, radius_m: 15.0, max_altitude_m: 12.0}
  # 3.5 (was 3.0): the reference peaks at 2.34 m/s and Eq. (39)'s force steps kick the vehicle
  # by up to 1.06 m/s (the hover's response, at rest): the reference's peak + that response,
  # rounded up to 0.25 m/s, as in hover and spiral (docs/campaigns.md "Results" 6)
  max_speed_m_s: 3.5
  max_tilt_deg: 35.0

sim:
  sensors: indoor_mocap      # a motion-capture lab feeding EKF2 (the default)
  disturbance: paper
  wind_gear: 0
  seed: 1
