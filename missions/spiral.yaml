# Paper Section 5.3 "Spiral trajectory": x = 0.5 sin(t), y = 0.5 cos(t), z = 0.5 t (m, z up),
# for 30 s, with the arm swinging as in Section 5.
#
# Flyable version: the paper's curve starts 0.5 m away from the vehicle (at (0, 0.5, 0)) and
# already moving (0.71 m/s); here
#  - the centre is omitted, so the spiral is shifted by (0, -0.5, 0) and begins exactly at
#    the start point (same curve, no position jump), and
#  - ramp_s: 2 makes the spiral's clock w speed up smoothly from rest over the first 2 s and
#    slow down to rest over the last 2 s (x = 0.5 sin(w), y = 0.5 cos(w) - 0.5, z = 0.5 w;
#    w = t - 1 s in between), so velocity and acceleration are continuous.
# The paper's exact reference: center_m: [0.0, 0.0, 0.0] and ramp_s: 0 (check then lists
# the jump at t = 0).
#
# The climb is 0.5 m/s: from the 2 m start point to about 16.5 m above home.
name: spiral
description: "Paper Sec. 5.3: spiral r = 0.5 m, 1 rad/s, climbing 0.5 m/s for 30 s (2 s ramps)"

takeoff:
  altitude_m: 2.0

segments:
  - type: spiral
    duration_s: 30.0
    radius_m: 0.5
    omega_rad_s: 1.0
    climb_m_s: 0.5
    phase_rad: 0.0
    ramp_s: 2.0

arm:
  profile: paper_swing

controller:
  name: cngftsm
  gains:                     # tuned in the sim for PX4's slower attitude loop (docs/flying.md)
    # alpha 2.5, lam 1.75 (was 3, 3): with alpha = lam = 3 PX4's attitude-loop lag over the
    # field spread drove a limit cycle into the speed rule in 19 of 40 draws, 2 of 40 now
    # (the best of six surfaces; not zero: campaigns/robustness_missions_cngftsm*.yaml;
    # docs/campaigns.md "Results" 4)
    position: {alpha: [2.5, 2.5, 2.5], lam: [1.75, 1.75, 1.75], boundary_layer: 0.02}
    rbf_position: {delta: 0.3, width: 2.0}
  handover: estimate         # preload the RBF with the wind PX4's hold is fighting
  attitude_lead_s: 0.1       # lead for PX4's attitude-loop lag (the sim's; docs/flying.md)

loop_rate_hz: 100

safety:
  geofence: {shape: cylinder, radius_m: 10.0, max_altitude_m: 20.0}
  # 2.0 (was 1.5): the reference peaks at 0.71 m/s (climbing 0.5 m/s) and Eq. (39)'s force
  # step at t = 10 s (12 N) kicks the vehicle by up to 1.06 m/s (the hover's response to the
  # same step, at rest), mostly upwards, along the climb: 1.5 tripped in 5 of 100 draws at
  # 1.50-1.64 m/s, every one at 11.1-11.2 s (docs/campaigns.md "Results" 6). The limit is
  # the reference's peak + that response, rounded up to 0.25 m/s (0.71 + 1.06 -> 2.0)
  max_speed_m_s: 2.0
  max_tilt_deg: 35.0

sim:
  sensors: indoor_mocap      # a motion-capture lab feeding EKF2 (the default)
  disturbance: paper
  wind_gear: 0
  seed: 1
